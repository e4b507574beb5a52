"""Training.

    bc       behaviour cloning: BCPolicy (MLP with input/output normalisation), train_bc
             (validation split by episode, seeded), save_policy / load_policy (plain
             state_dict + config.json, loaded with weights_only=True); used by the
             simulated studies and meant for the Crazyflie policy
    policy   the onboard Crazyflie policy trained from recorded datasets (issue 6)
    config   TrainConfig, the settings of a policy run (torch-free, for `safegil train --help`)

Nothing is imported here, so `import crazy_safegil.train.<module>` pays only for that module.
"""
