"""The safety monitor: envelope rules, context estimator, error detectors, fusion, metrics."""
