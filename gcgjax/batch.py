"""The minibatch contract between the replay buffer (producer) and the learner (consumer).

Axes: B = batch, T = number of observation positions (N + 1 when the config bootstraps, else 1),
N = label horizon (``Config.label_horizon``), H = model horizon (``Config.horizon``), A = action dim.
"""
from typing import NamedTuple

import jax


class Batch(NamedTuple):
    """Raw training windows, exactly as they were experienced.

    Window step n of sample b is the replay step ``start_b + n``. Nothing past an episode's end is
    masked here: labels, masks and the extend/clip choice (D7) are computed from ``done`` by
    ``gcgjax.targets``, so the decision lives in one place.
    """

    obs: jax.Array  # uint8[B, T, h, w, F]: obs[:, n] = the F-frame history ending at window step n,
    #                 frames from before that step's episode start zeroed.
    actions: jax.Array  # f32[B, H, A]: actions executed at window steps 0..H-1.
    rewards: jax.Array  # f32[B, N]: reward received for window step n.
    crash: jax.Array  # f32[B, N]: 1 where window step n ended in a collision.
    done: jax.Array  # f32[B, N]: 1 where the episode ended at window step n (crash or time limit).
