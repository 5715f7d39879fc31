"""The fleet: asynchronous cars (actors) and one learner as Ray actors, and the robot interface.

    python -m gcgjax.fleet --actors 4 --preset tiny --out runs/fleet    # see gcgjax/fleet/__main__.py

``protocol`` (what goes over the wire), ``learner`` (replay per car, updates, versions,
checkpoints), ``actor`` (a car's control loop), ``outbox`` (a car's unconfirmed chunks, in memory
or on disk), ``robot`` (the interface a real car implements, the simulated car, crash detection).
Beside, not inside, the synchronous loop ``gcgjax.loop``.
"""
