"""The configuration: one frozen dataclass, one named field per design decision (D1–D7 of the
paper's appendix; ``docs/design.md`` maps each to the reference code and the paper).

Every design decision is read in exactly one place (noted under each field). ``Config`` is parsed
by tyro for the CLI, so fields are plain types, Literals, tuples and nested frozen dataclasses.
Validation happens when a value is built (``__post_init__``): an impossible combination raises a
``ValueError`` that names the field.
"""
from __future__ import annotations

import dataclasses
import functools
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

Schedule = tuple[tuple[float, float], ...]
"""Piecewise-linear schedule: ``((env_step, value), ...)``, steps strictly increasing; constant
before the first and after the last point (``gcgjax.planner.schedule``)."""


@dataclass(frozen=True)
class ModelConfig:
    """The navigation graph (the paper's Fig. 3; ``docs/design.md``). Read by ``gcgjax.graph``."""

    obs_shape: tuple[int, int, int] = (36, 64, 4)
    """(height, width, frames) of one uint8 observation: the last F grayscale frames as channels."""
    action_dim: int = 1
    """A: action dimensions (normalised steering in [-1, 1])."""
    conv_channels: tuple[int, ...] = (32, 64, 64)
    """Output channels of the conv layers."""
    conv_kernels: tuple[int, ...] = (8, 4, 3)
    """Square kernel size of each conv layer."""
    conv_strides: tuple[int, ...] = (4, 2, 1)
    """Stride of each conv layer (SAME padding, ReLU)."""
    obs_fc: tuple[int, ...] = (256,)
    """Hidden FC widths after the conv stack (ReLU); a final FC of 2 * lstm_units follows (ReLU)."""
    action_fc: tuple[int, ...] = (16, 128)
    """Action branch, per step: FC widths (ReLU after each). The last is the LSTM input size."""
    lstm_units: int = 64
    """Units of the multiplicative-integration LSTM; the encoder output (2x this) is split into its
    initial (c, h)."""
    head_fc: tuple[int, ...] = (16,)
    """Per-step output heads: hidden FC widths (ReLU), then FC 1."""
    lstm_squash: Literal["none", "tanh"] = "none"
    """MI-LSTM pre-activations: "tanh" = squashed by tanh before the gate nonlinearities, the
    forget bias added after the squash (the reference code's cell: forget gate in [0.5, 0.88]);
    "none" = the gates read the raw pre-activations (Wu et al. 2016). Read by ``gcgjax.graph``;
    the choice and its measurement: ``docs/design.md``, "MI-LSTM"."""
    conv_impl: Literal["einsum", "lax", "pallas"] = "einsum"
    """How convolutions are computed: "einsum" = patch extraction + one GEMM (stays a batched GEMM
    when params are vmapped over seeds); "lax" = ``lax.conv_general_dilated`` (becomes a grouped
    convolution under a seed vmap: 4.43 against 2.31 ms a step at 3 seeds, H100, 94fa479);
    "pallas" = each conv one Pallas kernel (``gcgjax.conv_kernel``: patches gathered from the
    layer before's rows, the taps' products, bias and ReLU in one program an image; its backward
    in rows too), where the widths suit Triton (else "einsum"). Not the default: on an H200
    (4237d5c) it was 1-2% faster in 50-step chunks but 10% slower in the CLI's 500-step chunks
    (1.951 against 1.773 ms a step at 3 seeds; the CLI run 515.5 against 565.1 env-steps/s per
    seed), and on an H100 (7561906) 2.7-3.7% slower at both chunk lengths and replay sizes
    (``experiments/results/README.md``, sessions of 2026-12-25). Same numbers up to rounding
    (``experiments.check_conv_kernel`` checks it on a card)."""
    lstm_inputs: Literal["precompute", "per_step"] = "precompute"
    """How the LSTM inputs (action branch + W x) are computed: "precompute" = for all H steps at
    once (few big GEMMs; materialises f32[H, B, K, 4u]), "per_step" = inside the unrolled loop
    (more, smaller kernels; no big intermediate). Same numbers; a speed knob only."""
    planner_kernel: Literal["auto", "pallas", "xla"] = "auto"
    """How the planner rolls the graph out over its K sequences: "pallas" = one fused GPU kernel
    (gcgjax/fused.py: the H steps stay on chip, the action branch and W x computed there), "xla" =
    array ops (``Graph.predict``, with the action table where ``planner_inputs`` says), "auto"
    (default) = pallas on a GPU for a program of at least ``compile_options.AUTO_KERNEL_LANES``
    (8) training cars a device (seeds × ``train.cars``), else xla. Same function; the kernel's
    rounding differs (its products are TF32 on GPU unless precision is "highest", as the direct
    array ops'). At 128 sequences a program on 8 warps the kernel took 3.9% off the step at 64
    seeds and 2.3% at 8, and made it 10% longer at 3 (H100, dd77958 and a24fabe;
    experiments/results/README.md); its plans agree with the direct array ops' (100% same best
    sequence on 32 frames, J rank correlation 1.000000; H100, 32-sequence programs). With
    planner_dtype bfloat16 it misses the agreement bar (96.1% on 256 frames, CPU, interpreted)."""
    lstm_kernel: Literal["auto", "pallas", "xla"] = "auto"
    """How the update runs the MI-LSTM unroll's two sequential loops (forward; the backward's):
    "pallas" = one fused kernel each (gcgjax/fused.py), "xla" = array ops (~2 kernels a step),
    "auto" (default) = pallas on a GPU, else xla. Same function, rounding aside. With 16 windows
    a program and each step's loads issued a step ahead, the kernels are faster than the array
    ops at 3 seeds (H200, e6b341f with the two changes: 2.77 vs 2.90 ms a step; 2.35 vs 2.56
    with CONCURRENT CUDA graphs); before them, slower (H200: 2.98; H100 earlier: 4.20 vs 3.61)."""
    planner_dtype: Literal["float32", "bfloat16"] = "float32"
    """The planner's rollout arithmetic: "bfloat16" = the graph's weights and the big K x H
    intermediates (action branch, W x, hidden states) in bf16, products accumulated in f32, the
    LSTM's gate arithmetic and state in f32 (array ops: half the memory traffic; the fused kernel:
    bf16 tensor-core products, everything else on chip in f32), outputs back in f32;
    "float32" = as the updates. With the table (planner_inputs) only U h is bf16 (below).
    Training is always f32. A speed knob whose agreement with f32 is measured
    (``experiments/check_fused.py``: same first action, J's rank correlation; only the table's
    bf16 comes near the bar; ``experiments/check_bf16_products.py``: the kernel's arithmetic with
    only U h, only W x, or the action branch and W x in bf16 misses it on 1024 frames)."""
    planner_inputs: Literal["auto", "direct", "table"] = "auto"
    """How the planner's rollout computes the LSTM inputs W x(a) of its K x H actions: "direct" =
    the action branch and W as GEMMs over all of them (as the updates); "auto" (default) = the
    table where one rollout looks up at least twice as many actions as the table has pieces
    (``action_table.pays_off``: the paper's one car, K=4096 x H=16, against 2,193 pieces), else
    "direct" (the tiny preset's K=32 x H=16, where building the table costs more than the GEMMs
    it replaces: 48.9 -> 35.2 ms a step, 4 seeds on 2 CPU cores, ``experiments.profile_step
    --preset tiny --seeds 4 --env empty_hallway --chunk 50``); "table" = for
    a scalar action the branch + W is a continuous piecewise-affine function of a, tabulated once
    per plan (its kinks in [-1, 1], slope and intercept per piece: ``gcgjax.action_table``), then
    a binary search and one multiply-add per (sequence, step). Same function, rounding aside
    (the table is true f32; "direct" rounds at ``matmul_precision``); a plan of one observation
    at K=4096, H=16 is 2.60 GFLOP of products, not 6.86 (``experiments.bench_graph``'s traced
    count: the LSTM inputs' ~15x fewer, the table's build included; U h's the same), and has
    no [H, B, K, 128] or [H, B, K, 4u] intermediate (looked up step by step, so each step's
    lookup fuses into its gate arithmetic). The fused kernel computes its own inputs under
    "auto"; under "table" it too looks them up (f32 planning only: a third of its products, but
    slower with the table built each step; H100, 7dc2b76: 34.59 against 24.54 ms a step at 64
    seeds). Other action branches (action_dim > 1, too many kinks) use "direct".
    With bf16 planning only U h's operands are rounded to bf16 (f32 accumulation); W x, the
    initial state, hidden states and heads stay f32 (CPU: 99.2% same best sequence on 256 frames, 98.7% on 1024,
    rank correlation >= 0.99994; TF32, the GPU's f32 default, 99.0% on the same 1024; bf16
    everywhere: 84%). Training and anything that needs gradients always use the direct path.
    H200 (9ced7cf): 3.293 -> 3.041 ms a step at 3 seeds, 6 plans 1.432 -> 1.118 ms; against the
    card's TF32 "direct", 99.6% same best sequence, rank correlation >= 0.999994 (256 frames).
    The table's bf16 there: 3.023 ms, 98.4% same best sequence (under the 99% bar)."""
    matmul_precision: Literal["default", "high", "highest"] = "high"
    """Precision passed to every matmul/conv of the graph (``jax.lax.Precision``), pinned here so
    no global flag changes results silently. On H100: "default" and "high" = TF32 tensor cores
    (10-bit mantissa, fp32 range and accumulation), "highest" = true fp32 (what the 2017
    reference computed; ~7x lower peak). On CPU all three are fp32. Default "high": TF32 is ample
    for these small nets and keeps many-seed planning off the fp32 compute ceiling."""


@dataclass(frozen=True)
class PlannerConfig:
    """Action selection, argmax_A J(s, A) (the paper's §IV). Read by ``gcgjax.planner``."""

    kind: Literal["random_shooting", "cem"] = "random_shooting"
    """Random shooting (the paper's `ours`) or the cross-entropy method (probcoll)."""
    num_samples: int = 4096
    """K: sequences evaluated per observation by random shooting."""
    cem_init_samples: int = 2048
    """CEM: uniform samples in the first iteration."""
    cem_samples: int = 256
    """CEM: samples drawn from the fitted Gaussian in each later iteration."""
    cem_elites: int = 16
    """CEM: elites used to refit the Gaussian."""
    cem_iters: int = 3
    """CEM: refinement iterations after the initial one."""
    cem_warm_start: bool = True
    """CEM: include the previous plan shifted by one step among the initial candidates."""
    target_samples: int = 100
    """Random sequences over which the online net picks a* for the double-Q bootstrap target."""


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser (``docs/design.md``, "Optimiser"). Read by ``gcgjax.learner``."""

    lr: float = 1e-4
    """Adam learning rate."""
    adam_eps: float = 1e-4
    """Adam epsilon."""
    clip_norm: float = 10.0
    """Clip the gradient to this norm (after weight decay is added), per ``clip``."""
    clip: Literal["per_tensor", "global"] = "per_tensor"
    """"per_tensor" = each parameter tensor's gradient clipped to ``clip_norm`` on its own (the
    reference code); "global" = the whole gradient clipped by its global norm."""
    weight_decay: float = 1e-6
    """Coupled L2 weight decay: adds wd * param to the gradient (= 0.5 * wd * ||param||^2 in the
    loss, as the reference's regulariser), before clipping and Adam; on the params ``decay_on``."""
    decay_on: Literal["kernels", "all"] = "kernels"
    """"kernels" = weight matrices only (conv/dense kernels, the LSTM's W and U; no biases, no
    alpha/beta: the reference code); "all" = every parameter."""


@dataclass(frozen=True)
class ExploreConfig:
    """Exploration while training (``docs/design.md``). Read by ``gcgjax.planner.explore``."""

    gaussian_sigma: Schedule = ((0.0, 0.25), (8e4, 0.05), (2.4e5, 0.005))
    """Std of Gaussian noise added to the planned action (then clipped to [-1, 1]), by env step."""
    epsilon: Schedule = ((0.0, 1.0), (8e4, 0.1), (1.6e5, 0.01))
    """Probability of replacing the action by a uniform random one, by env step."""


@dataclass(frozen=True)
class TrainConfig:
    """The loop's sizes and schedules (``docs/design.md``). Read by ``gcgjax.loop`` / ``gcgjax.train``."""

    env: str = "cluttered_hallway"
    """World name in the ``envs`` registry."""
    env_mode: Literal["lifelong", "reset"] = "lifelong"
    """Training world mode: lifelong (back up after a crash) or reset (teleport to a restart pose)."""
    total_steps: int = 800_000
    """Environment steps per seed."""
    random_steps: int = 4_000
    """Uniform random actions before this env step."""
    learning_starts: int = 1_000
    """No gradient updates before this env step."""
    updates_per_step: int = 4
    """Gradient steps per environment step."""
    batch_size: int = 32
    """Windows per minibatch."""
    target_update_every: int = 5_000
    """Copy online -> target params every this many env steps."""
    cars: int = 1
    """Training cars per seed, vmapped, sharing the seed's learner and replay: each step plans for
    all of them in one call and stores one transition of each (the paper: 1). Hours of driving
    grow by this factor per step; updates per step stay ``updates_per_step``."""
    schedule_clock: Literal["steps", "transitions"] = "steps"
    """What ``random_steps``, ``learning_starts`` and the ``explore`` schedules count: env steps
    (the paper's reading), or transitions stored (steps × ``cars``), so that runs with different
    ``cars`` explore alike per hour of driving. The same when ``cars`` is 1. Read by the
    synchronous loop; the fleet (``gcgjax.fleet``) always counts transitions (the learner's,
    received from all its cars), as it runs one round of updates per transition."""
    eval_every: int = 1
    """M: the eval car drives one step every M env steps (steps 0, M, 2M, ...; 1, the default:
    every step). M > 1 plans for it on one step in M only: the same evaluation (whole greedy
    episodes in the reset world, params fixed per episode) at 1/M of its cost, with M times fewer
    episodes per hour of driving. Read by the synchronous loop; the fleet evaluates at its end."""
    eval_plan: Literal["batched", "apart", "stream"] = "apart"
    """How the eval car's plan is launched (the same numbers in each; a speed knob): "apart" (the
    default), its own call, which depends on nothing this step computes before it (its episode's
    params, its own frame), so CONCURRENT CUDA graphs run it beside the updates (H200, 3 seeds,
    48ce03c with the two-level search: 2.08 ms a step against 2.21 batched, 2026-12-21);
    "batched" with the one training car's, as one call vmapped over the two (params, obs) pairs
    (fewer launches); "stream",
    apart and on a second GPU stream (``jax.experimental.compute_on("gpu_stream:1")``; as
    "apart" off a GPU). Whether either overlaps is up to XLA's schedule (``profile_step
    --static`` counts what runs between the stream call's start and done: 0 with jaxlib 0.10.2 and
    0.11.2, also under ``--xla_gpu_experimental_stream_annotation`` or the latency-hiding
    scheduler's flag) and not yet timed on a GPU. With ``cars`` > 1 the calls are apart anyway."""
    cuda_graphs: Literal["concurrent", "xla"] = "concurrent"
    """How XLA orders the kernels of the CUDA graphs it builds for the run's programs (the
    chunk, the fleet's learner and cars, offline learning; GPU only;
    ``gcgjax.compile_options``): "concurrent" = from their data dependencies, so independent
    kernels may run at once (the eval car's plan beside the training car's, weight gradients
    beside the recurrence); "xla" = XLA's default. The same kernels either way; a speed knob
    (H200, 5d1c447, 3 seeds: 2.40 vs 2.83 ms a step). An
    ``--xla_gpu_command_buffer_scheduling_mode`` in ``XLA_FLAGS`` wins over it."""
    dot_merger: Literal["auto", "off", "xla"] = "auto"
    """Whether XLA may join products that share an operand into one GEMM (GPU only;
    ``gcgjax.compile_options``): "off" keeps them apart; "xla" = XLA's default, which at a few
    seeds joins the planner's per-step heads back into one product after a concatenation of all
    the steps' hidden states, and the plan's first conv with the updates' (the plan then waits
    for the updates' sampling); "auto" = "off" for a program of at most 8 seeds a device, else
    "xla". The same sums either way; a speed knob (H100, c2f6f5e, 3 seeds: 1.977 against 2.113
    ms a step off; 64 seeds: 26.256 against 25.943). A ``--xla_gpu_dot_merger_threshold_mb`` in
    ``XLA_FLAGS`` wins over it."""
    learn_replay: Literal["after_store", "before_store"] = "after_store"
    """Which replay a step's updates sample: "after_store" (the default, Alg. 1's and the
    reference code's order), the replay with this step's transitions stored; "before_store", the
    replay as the step found it, so the newest transitions wait one step to be sampled. Then the
    updates need nothing the step's plan and env steps compute, and CONCURRENT CUDA graphs
    (``cuda_graphs``) may run them beside planning: a speed knob at a few seeds, where a step is
    bound by its chain of dependent kernels. It also leaves the windows ending at the newest
    transition out of one step's sample."""
    replay_capacity: int = 1_000_000
    """Replay capacity in stored transitions (each frame once; ``cars`` of them per env step)."""
    chunk_steps: int = 500
    """Env steps per compiled scan call."""
    checkpoint_every: int = 100_000
    """Checkpoint every this many env steps (and at the end). A checkpoint holds the replay: at
    the default capacity about 2.3 GB a seed. So 8 saves in a paper run of 8e5 steps, one every
    ~3 minutes on an H100; 10,000 (the default until 2026-12-24) saved 80 times, every ~20 s."""


@dataclass(frozen=True)
class Config:
    """A GCG variant: the design decisions D1–D7 plus all sizes. See ``gcgjax.variants``."""

    output: Literal["collision", "value"] = "collision"
    """D1: what the graph predicts per step — collision probabilities, or rewards + values (Q)."""
    horizon: int = 16
    """D2: H, the model horizon (actions per evaluated sequence)."""
    label_horizon: int | None = None
    """N, the label horizon: window steps with labels. None -> H. N > H only for H == 1 (N-step
    Q-learning); N < H leaves steps N..H-1 without labels (masked)."""
    bootstrap: bool = False
    """D3: bootstrap the labels with a target network (double-Q over planner.target_samples)."""
    loss: Literal["ce", "mse"] = "ce"
    """D4: sigmoid cross-entropy (collision only) or mean squared error."""
    increasing: bool = False
    """D5: force collision outputs non-decreasing over the horizon (form: ``increasing_form``)."""
    increasing_form: Literal["relu_sum", "hazard"] = "relu_sum"
    """D5's form (with ``increasing``): "relu_sum" = out_h = l_0 + sum_{1<=i<=h} relu(l_i) on the
    raw outputs (the reference code); "hazard" = the logit of the cumulative hazard
    1 - prod_{i<=h} (1 - sigmoid(l_i)). Read by ``gcgjax.graph``."""
    collision_mse_on: Literal["raw", "sigmoid"] = "raw"
    """Collision models with loss="mse": "raw" = the linear output regresses to the 0/1 labels and
    J = -mean_h out_h (the reference code; sigmoid only inside the CE loss); "sigmoid" = MSE on
    sigmoid(out) and J = -mean_h sigmoid(out_h) (the paper's probabilities). Read by
    ``gcgjax.targets.collision_prob``."""
    value_estimate: Literal["mean", "final"] = "mean"
    """Value models: the sequence score used by J and by the bootstrap target — "mean" = mean over
    h of Q_h (the reference configs' values_softmax), "final" = Q_{H-1}, the full-horizon
    estimate (the paper's formula). Read by ``gcgjax.targets.sequence_score``."""
    target_horizon: int | None = None
    """Value models with bootstrap: length of the random action sequences a* is chosen from for
    the target (the reference's get_action_target H, <= H). None -> H. Shorter than N: the last
    step's Q is repeated up to N before the mean (as the reference pads). Read by
    ``gcgjax.targets.bootstrap_values``."""
    prioritized: bool = False
    """D6: half of each minibatch from windows ending in a crash (read by the replay)."""
    window_end: Literal["extend", "clip"] = "extend"
    """D7: windows that cross an episode end — "extend": pad with random actions, reward 0, done,
    collision label held at 1; "clip": mask the steps past the end out of the loss."""
    gamma: float = 0.99
    """Discount of value targets and of Q_h = sum_i gamma^i r_i + gamma^(h+1) V_h."""
    nstep_average: bool = False
    """H == 1 with N > 1: regress the single Q to the average of the 1..N-step targets (else to the
    N-step target)."""
    policy: Literal["planner", "random"] = "planner"
    """Act by planning (argmax J) or uniformly at random (the `random` baseline)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    # ------------------------------------------------------------------ derived sizes
    @property
    def label_steps(self) -> int:
        """N resolved: label_horizon, or H when it is None."""
        return self.horizon if self.label_horizon is None else self.label_horizon

    @property
    def obs_steps(self) -> int:
        """T, observation positions per training window (Batch.obs axis 1): N + 1 when
        bootstrapping (targets need s_{n+1}), else 1."""
        return self.label_steps + 1 if self.bootstrap else 1

    def replace(self, **kw: Any) -> "Config":
        """A copy with top-level fields replaced (validated again)."""
        return dataclasses.replace(self, **kw)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        _check(self)


def _fail(name: str, msg: str) -> None:
    raise ValueError(f"config field `{name}`: {msg}")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        _fail(name, f"must be > 0, got {value!r}")


def _check_schedule(name: str, points: Schedule) -> None:
    if len(points) == 0:
        _fail(name, "needs at least one (step, value) point")
    steps = [float(p[0]) for p in points]
    if any(len(p) != 2 for p in points):
        _fail(name, f"points must be (step, value) pairs, got {points!r}")
    if any(b <= a for a, b in zip(steps, steps[1:])):
        _fail(name, f"steps must be strictly increasing, got {steps}")
    if any(not 0.0 <= float(p[1]) for p in points):
        _fail(name, f"values must be >= 0, got {points!r}")


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _check_choices(obj, prefix: str = "") -> None:
    """Every ``Literal`` field of ``obj`` and its sub-configs holds one of its choices: the
    annotation is the one list of them."""
    for f in dataclasses.fields(obj):
        value, hint = getattr(obj, f.name), _hints(type(obj))[f.name]
        if dataclasses.is_dataclass(value):
            _check_choices(value, f"{prefix}{f.name}.")
        elif typing.get_origin(hint) is Literal and value not in typing.get_args(hint):
            choices = ", ".join(repr(x) for x in typing.get_args(hint))
            _fail(prefix + f.name, f"must be one of {choices}, got {value!r}")


def _check(c: Config) -> None:
    _check_choices(c)
    if c.horizon < 1:
        _fail("horizon", f"must be >= 1, got {c.horizon}")
    if c.label_horizon is not None:
        if c.label_horizon < 1:
            _fail("label_horizon", f"must be >= 1 or None, got {c.label_horizon}")
        if c.label_horizon > c.horizon and c.horizon != 1:
            _fail("label_horizon", f"N={c.label_horizon} > horizon H={c.horizon} is only "
                  "meaningful for H == 1 (N-step Q-learning)")
    if c.label_steps > c.horizon:  # N-step Q-learning
        if c.output != "value" or not c.bootstrap:
            _fail("label_horizon", "N > H (N-step Q-learning) needs output='value' and "
                  "bootstrap=True")
    if c.loss == "ce" and c.output == "value":
        _fail("loss", "cross-entropy needs output='collision' (values are not probabilities)")
    if c.increasing and c.output != "collision":
        _fail("increasing", "increasing outputs are collision probabilities; needs "
              "output='collision'")
    if c.nstep_average and not (c.output == "value" and c.horizon == 1 and c.label_steps > 1):
        _fail("nstep_average", "averaging 1..N-step targets needs output='value', horizon=1 "
              "and label_horizon > 1")
    if c.increasing and c.increasing_form == "hazard" and c.loss == "mse" \
            and c.collision_mse_on == "raw":
        _fail("increasing_form", "the cumulative hazard is a logit; with loss='mse' it needs "
              "collision_mse_on='sigmoid'")
    if c.value_estimate == "final" and c.output != "value":
        _fail("value_estimate", "Q_{H-1} is a value-model estimate; needs output='value'")
    if c.target_horizon is not None:
        if not (c.bootstrap and c.output == "value"):
            _fail("target_horizon", "a shorter target sequence is a value-model bootstrap option "
                  "(the reference pads its Q up to N); needs output='value' and bootstrap=True")
        if not 1 <= c.target_horizon <= c.horizon:
            _fail("target_horizon", f"must be in [1, horizon={c.horizon}], got {c.target_horizon}")
    if not 0.0 <= c.gamma <= 1.0:
        _fail("gamma", f"must be in [0, 1], got {c.gamma}")

    m = c.model
    if len(m.obs_shape) != 3 or any(s < 1 for s in m.obs_shape):
        _fail("model.obs_shape", f"must be (h, w, frames) of positive ints, got {m.obs_shape}")
    _positive("model.action_dim", m.action_dim)
    if not (len(m.conv_channels) == len(m.conv_kernels) == len(m.conv_strides)):
        _fail("model.conv_channels", "conv_channels, conv_kernels, conv_strides need equal lengths")
    for name in ("conv_channels", "conv_kernels", "conv_strides", "obs_fc", "action_fc",
                 "head_fc"):
        for v in getattr(m, name):
            _positive(f"model.{name}", v)
    if len(m.action_fc) == 0:
        _fail("model.action_fc", "needs at least one layer (its width is the LSTM input)")
    _positive("model.lstm_units", m.lstm_units)

    p = c.planner
    for name in ("num_samples", "cem_init_samples", "cem_samples", "cem_elites", "target_samples"):
        _positive(f"planner.{name}", getattr(p, name))
    if p.cem_iters < 0:
        _fail("planner.cem_iters", f"must be >= 0, got {p.cem_iters}")
    if p.cem_elites > min(p.cem_init_samples, p.cem_samples):
        _fail("planner.cem_elites", f"{p.cem_elites} elites need at least that many samples per "
              f"iteration (init {p.cem_init_samples}, per iteration {p.cem_samples})")

    o = c.optim
    _positive("optim.lr", o.lr)
    _positive("optim.adam_eps", o.adam_eps)
    _positive("optim.clip_norm", o.clip_norm)
    if o.weight_decay < 0:
        _fail("optim.weight_decay", f"must be >= 0, got {o.weight_decay}")

    _check_schedule("explore.gaussian_sigma", c.explore.gaussian_sigma)
    _check_schedule("explore.epsilon", c.explore.epsilon)
    if any(float(v) > 1.0 for _, v in c.explore.epsilon):
        _fail("explore.epsilon", "probabilities must be <= 1")

    t = c.train
    for name in ("total_steps", "updates_per_step", "batch_size", "target_update_every",
                 "replay_capacity", "chunk_steps", "checkpoint_every", "cars", "eval_every"):
        _positive(f"train.{name}", getattr(t, name))
    for name in ("random_steps", "learning_starts"):
        if getattr(t, name) < 0:
            _fail(f"train.{name}", f"must be >= 0, got {getattr(t, name)}")


# ------------------------------------------------------------------ (de)serialisation
def config_to_dict(cfg: Config) -> dict:
    """Nested plain dict of every field (JSON-ready: tuples become lists)."""
    return dataclasses.asdict(cfg)


def config_from_dict(d: Mapping[str, Any]) -> Config:
    """Inverse of ``config_to_dict``: JSON lists back to tuples, sections back to dataclasses.

    A field missing from ``d`` takes its default (a record written before the field existed);
    an unknown key or a non-dict section raises ``ValueError``; bad values fail validation.
    """
    return _build(Config, d, "")


def _build(cls: type, values: Any, where: str):
    if not isinstance(values, Mapping):
        section = where.rstrip(".") or "config"
        raise ValueError(f"config section `{section}`: expected an object, got "
                         f"{type(values).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown config field(s) {[where + k for k in unknown]}")
    kw = {}
    for name, v in values.items():
        f = fields[name]
        if f.default_factory is not dataclasses.MISSING:  # a nested section
            kw[name] = _build(type(f.default_factory()), v, f"{where}{name}.")
        else:
            kw[name] = _tuples(v)
    return cls(**kw)


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


# ------------------------------------------------------------------ command line
def parse_args(args: list[str], default: Config | None = None) -> Config:
    """A Config from command-line flags on ``default`` (tyro: the one way to override a config),
    e.g. ``parse_args(["--horizon=4", "--planner.num-samples=256"], variants.get("dql"))``.

    Raises ``ValueError`` on an unknown flag or a bad value (tyro prints what was wrong).
    """
    import tyro

    from envs.cli_help import with_field_help  # here: envs' package import loads the simulator
    try:
        return tyro.cli(with_field_help(Config), args=list(args), default=default or Config())
    except SystemExit as e:
        if e.code:
            raise ValueError(f"bad config flags {list(args)}") from None
        raise
