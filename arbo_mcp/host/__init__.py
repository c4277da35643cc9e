"""The trusted host: a run's options and run.toml, schedule, round loop, budget, journal, agent launch."""
