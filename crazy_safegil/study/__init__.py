"""The simulated studies of SAFE-GIL (sections V-A navigation, V-B taxiing).

    envs      batched Dubins course and taxi runway (dynamics, failure, goal, cost)
    values    the study's value function via the reach engine, cached by content hash
    methods   bc, safegil, gaussian, uniform, dart, dagger, safegil+dagger, bc+filter, safegil+filter
    evaluate  collision / goal / time-out rates and cost over safe trajectories
    runner    methods x demos x seeds in a process pool, held-out evaluation states
    report    results.md and paper-style figures
    cli       `safegil study dubins|taxi`
"""
