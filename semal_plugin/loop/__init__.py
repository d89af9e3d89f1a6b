"""The active-learning loop: run config, controller, run directory, labelled pool, oracle, regions
(SEEDS or whole images), scoring into PoolStats, ViewAL's cross-view statistics, metrics."""
