"""priorlens.model: everything that computes (geometry, logs, synthetic world, priors, detector)."""
