"""The trusted host: schedule, round loop, budget, journal and the `arbo` command line."""
