"""The simulated studies of SAFE-GIL (sections V-A navigation, V-B taxiing).

    envs      batched Dubins course and taxi runway (dynamics, failure, goal, cost)
    experts   the MPC (navigation) and PID (taxiing) experts, acting on the true state
    camera    the taxi study's nose camera: batched pinhole rendering of the runway
    observe   what the imitator sees: the state, or the camera image
    values    the study's value function via the reach engine, cached by content hash
    methods   bc, safegil, gaussian, uniform, dart, dagger, safegil+dagger, bc+filter, safegil+filter
    evaluate  collision / goal / time-out rates and cost over safe trajectories
    stats     means, 95 % intervals over seeds, spread over seed bases, paired comparisons
    runner    methods x demos x seeds x seed bases, held-out evaluation starts
    backends  where the tasks run: serially, a local process pool, or Ray
    report    results.md and paper-style figures
    cli       `safegil study dubins|taxi`
"""
