"""The navigation layer: closed reference paths, curvature-bounded splines, pure pursuit and avoidance.

Usable by any policy: it reads the estimated pose from an observation, never the true one.
"""
