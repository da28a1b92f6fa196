"""The filter layer: motion models, particle filter, likelihoods, recovery and the paper's fusion rules.

Knows nothing of physics or the simulator: it consumes odometry and
:class:`~coopnav_env.filter.measurements.Detections`, so the real-data replay
(:mod:`coopnav_env.mrclam`) runs on it alone.
"""
