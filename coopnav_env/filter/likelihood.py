"""Range-bearing measurement models for the particle filter (paper eq. 9-14, 22-23).

A *term* is one measurement between a robot and an anchor (the fixed beacon, or
a teammate: at its communicated estimate, or, per particle, at a particle drawn
from the teammate's belief). Either the robot observes the anchor
(``robot_observes=True``: bearing in the particle's frame) or the anchor
observes the robot (bearing in the anchor's frame). :func:`term_log_likelihood`
evaluates many terms over all particles in one call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import FilterConfig
from coopnav_env.filter import kernels
from coopnav_env.filter.kinematics import FloatArray, wrap_angle

_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class MeasurementModel:
    """How a particle's simulated measurement is compared with the real one.

    ``kind="gaussian"``: ``log N(d_rho; 0, sigma_rho^2) + log N(d_phi; 0, sigma_phi^2)``,
    optionally mixed with a uniform outlier density over ``[0, range_max] x (-pi, pi]``.
    ``kind="paper"``: ``eta / (kappa_rho |d_rho|) / (kappa_phi |d_phi|)`` (eq. 11-13),
    each ``|d|`` floored at ``min_error`` so the division never blows up.
    """

    kind: str = "gaussian"
    range_sigma_m: float = FilterConfig.range_sigma_m
    bearing_sigma_rad: float = FilterConfig.bearing_sigma_rad
    outlier_probability: float = 0.0
    outlier_range_max_m: float = 10.0
    kappa_range: float = 1.0
    kappa_bearing: float = 1.0
    eta: float = 1.0
    min_error_range_m: float = 0.01
    min_error_bearing_rad: float = 0.005
    teammate_second_order: bool = False  # widen bearings by the anchor's curvature term (bearing_curvature_variance)

    @classmethod
    def from_filter_config(cls, config: FilterConfig, outlier_range_max_m: float) -> MeasurementModel:
        """The model a :class:`FilterConfig` describes."""
        return cls(
            kind=config.likelihood,
            range_sigma_m=config.range_sigma_m,
            bearing_sigma_rad=config.bearing_sigma_rad,
            outlier_probability=config.outlier_probability,
            outlier_range_max_m=outlier_range_max_m,
            kappa_range=config.paper_kappa_range,
            kappa_bearing=config.paper_kappa_bearing,
            min_error_range_m=config.paper_min_error_range_m,
            min_error_bearing_rad=config.paper_min_error_bearing_rad,
            teammate_second_order=config.teammate_second_order,
        )

    def log_likelihood(
        self,
        range_error: FloatArray,
        bearing_error: FloatArray,
        extra_range_var: FloatArray | float = 0.0,
        extra_bearing_var: FloatArray | float = 0.0,
    ) -> FloatArray:
        """Log likelihood of range errors [m] and wrapped bearing errors [rad].

        ``extra_*_var`` widen the Gaussian (teammate belief spread); the paper
        model ignores them.
        """
        if self.kind == "paper":
            p_range = self.kappa_range * np.maximum(np.abs(range_error), self.min_error_range_m)
            p_bearing = self.kappa_bearing * np.maximum(np.abs(bearing_error), self.min_error_bearing_rad)
            return np.log(self.eta) - np.log(p_range) - np.log(p_bearing)
        range_var = self.range_sigma_m**2 + np.asarray(extra_range_var)
        bearing_var = self.bearing_sigma_rad**2 + np.asarray(extra_bearing_var)
        log_gauss = -0.5 * (
            range_error**2 / range_var + bearing_error**2 / bearing_var + np.log(range_var) + np.log(bearing_var)
        ) - _LOG_2PI
        if self.outlier_probability <= 0:
            return log_gauss
        log_uniform = -np.log(self.outlier_range_max_m) - _LOG_2PI
        return np.logaddexp(np.log1p(-self.outlier_probability) + log_gauss, np.log(self.outlier_probability) + log_uniform)


def simulated_range_bearing(
    particles: FloatArray, anchors: FloatArray, robot_observes: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """Measurements each particle would produce for each term (eq. 9-10, 22-23).

    Args:
        particles: ``(K, M, 3)`` particles of the robot each term belongs to.
        anchors: ``(K, 3)`` anchor poses (beacon or communicated teammate estimate),
            or ``(K, M, 3)``: one anchor pose per particle (drawn teammate particles).
        robot_observes: ``(K,)`` True where the robot measures the anchor.

    Returns:
        ``range (K, M)`` [m] and ``bearing (K, M)`` [rad] in the observer's frame.
    """
    per_particle = anchors if anchors.ndim == 3 else anchors[:, None, :]
    dx = per_particle[..., 0] - particles[..., 0]
    dy = per_particle[..., 1] - particles[..., 1]
    ranges = np.hypot(dx, dy)
    direction = np.arctan2(dy, dx)
    bearing_from_robot = direction - particles[..., 2]
    bearing_from_anchor = direction + np.pi - per_particle[..., 2]
    bearings = wrap_angle(np.where(robot_observes[:, None], bearing_from_robot, bearing_from_anchor))
    return ranges, bearings


def range_bearing_jacobian(poses: FloatArray, anchors: FloatArray, robot_observes: NDArray[np.bool_]) -> FloatArray:
    """Range and bearing of each term differentiated by the robot's pose, ``(K, 2, 3)``.

    Rows: range [m], bearing [rad]; columns: x [m], y [m], heading [rad] of the robot
    at ``poses (K, 3)``, against ``anchors (K, 3)``, as in :func:`simulated_range_bearing`.
    """
    dx = anchors[:, 0] - poses[:, 0]
    dy = anchors[:, 1] - poses[:, 1]
    range_sq = np.maximum(dx * dx + dy * dy, 1e-6)
    distance = np.sqrt(range_sq)
    jacobian = np.zeros((len(poses), 2, 3))
    jacobian[:, 0, 0] = -dx / distance
    jacobian[:, 0, 1] = -dy / distance
    # The direction anchor - robot turns the same way whoever observes; only the robot's own heading enters.
    jacobian[:, 1, 0] = dy / range_sq
    jacobian[:, 1, 1] = -dx / range_sq
    jacobian[:, 1, 2] = np.where(robot_observes, -1.0, 0.0)
    return jacobian


def bearing_curvature_variance(position_var: FloatArray, measured_range: FloatArray) -> FloatArray:
    """Second-order bearing variance [rad^2] of an anchor whose position is uncertain by ``position_var`` [m^2] per axis.

    The bearing to an anchor at range ``r`` [m] bends in the anchor's position: its Hessian
    there is ``1/r^2`` off the diagonal of the range-bearing frame and zero on it, so an
    isotropic position error of variance ``s`` adds ``1/2 tr(H S H S) = s^2 / r^4`` to the
    first-order ``s / r^2`` (Gelb's second-order filter) and shifts the mean bearing by
    nothing (the bearing is harmonic); for an anisotropic error ``s`` the mean of the two axes
    overstates the exact ``s_u s_v + s_uv^2``. A 0.3 m belief 2 m away adds 1.3 times the
    variance of a 0.02 rad sensor, 1 m away 20 times; a 5 cm belief 2 m away 0.1 %. The range
    needs no such term: its first-order ``s`` already exceeds its spread about the linearized
    value.
    """
    return position_var**2 / np.maximum(measured_range, 0.1) ** 4


def extra_variances(
    n_terms: int,
    robot_observes: NDArray[np.bool_],
    measured_range: FloatArray,
    anchor_covariance: FloatArray | None = None,
    extra_range_var: FloatArray | None = None,
    second_order: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Variance ``(K,)`` added to each term's range [m^2] and bearing [rad^2].

    ``anchor_covariance (K, 3, 3)`` widens the noise by the anchor's own
    uncertainty: range variance by its mean position variance, bearing variance
    by that over range^2, plus its heading variance when the anchor is the
    observer, plus with ``second_order`` the curvature term of
    :func:`bearing_curvature_variance`. ``extra_range_var (K,)`` [m^2] adds to the
    range variance (a sensor whose noise grows with range).
    """
    range_var = np.zeros(n_terms)
    bearing_var = np.zeros(n_terms)
    if anchor_covariance is not None:
        range_var = 0.5 * (anchor_covariance[:, 0, 0] + anchor_covariance[:, 1, 1])
        heading_var = np.where(robot_observes, 0.0, anchor_covariance[:, 2, 2])
        bearing_var = range_var / np.maximum(measured_range, 0.1) ** 2 + heading_var
        if second_order:
            bearing_var = bearing_var + bearing_curvature_variance(range_var, measured_range)
    if extra_range_var is not None:
        range_var = range_var + extra_range_var
    return range_var, bearing_var


def term_log_likelihood(
    model: MeasurementModel,
    particles: FloatArray,
    anchors: FloatArray,
    robot_observes: NDArray[np.bool_],
    measured_range: FloatArray,
    measured_bearing: FloatArray,
    anchor_covariance: FloatArray | None = None,
    extra_range_var: FloatArray | None = None,
) -> FloatArray:
    """Log likelihood ``(K, M)`` of K terms over M particles.

    ``anchor_covariance`` and ``extra_range_var`` widen the noise as in
    :func:`extra_variances`.
    """
    ranges, bearings = simulated_range_bearing(particles, anchors, robot_observes)
    range_error = measured_range[:, None] - ranges
    bearing_error = wrap_angle(measured_bearing[:, None] - bearings)
    if anchor_covariance is None and extra_range_var is None:
        return model.log_likelihood(range_error, bearing_error)
    n_terms = len(measured_range)
    range_var, bearing_var = extra_variances(
        n_terms, robot_observes, measured_range, anchor_covariance, extra_range_var, model.teammate_second_order
    )
    return model.log_likelihood(range_error, bearing_error, range_var[:, None], bearing_var[:, None])


def accumulate_term_log_likelihood(
    model: MeasurementModel,
    particles: FloatArray,
    robot_index: NDArray[np.int64],
    anchors: FloatArray,
    robot_observes: NDArray[np.bool_],
    measured_range: FloatArray,
    measured_bearing: FloatArray,
    anchor_covariance: FloatArray | None = None,
    backend: str = "numpy",
    extra_range_var: FloatArray | None = None,
) -> FloatArray:
    """Sum of term log likelihoods per filter: ``(B, M)`` for ``particles (B, M, 3)``.

    Term k belongs to filter ``robot_index[k]``; the other arguments are as in
    :func:`term_log_likelihood` (``anchors`` ``(K, 3)`` or per particle ``(K, M, 3)``).
    ``backend="numba"`` runs one fused kernel.
    """
    total = np.zeros(particles.shape[:2])
    if backend != "numba":
        log_likelihood = term_log_likelihood(
            model,
            particles[robot_index],
            anchors,
            robot_observes,
            measured_range,
            measured_bearing,
            anchor_covariance,
            extra_range_var,
        )
        np.add.at(total, robot_index, log_likelihood)
        return total
    range_var, bearing_var = extra_variances(
        len(robot_index), robot_observes, measured_range, anchor_covariance, extra_range_var, model.teammate_second_order
    )
    params = np.array(
        [
            model.range_sigma_m,
            model.bearing_sigma_rad,
            model.outlier_probability,
            -np.log(model.outlier_range_max_m) - _LOG_2PI,
            model.kappa_range,
            model.kappa_bearing,
            model.eta,
            model.min_error_range_m,
            model.min_error_bearing_rad,
        ]
    )
    kind = kernels.KIND_PAPER if model.kind == "paper" else kernels.KIND_GAUSSIAN
    anchor_rows = np.ascontiguousarray(anchors if anchors.ndim == 3 else anchors[:, None, :], dtype=np.float64)
    robot_index = np.ascontiguousarray(robot_index, dtype=np.int64)
    # Adjacent terms of one robot with the same anchor poses are the two directions of one observation.
    pair_next = np.zeros(len(robot_index), dtype=np.bool_)
    if len(robot_index) > 1:
        pair_next[:-1] = (robot_index[:-1] == robot_index[1:]) & np.all(anchor_rows[:-1] == anchor_rows[1:], axis=(1, 2))
    kernels.accumulate_log_likelihood(
        particles,
        robot_index,
        anchor_rows,
        np.ascontiguousarray(robot_observes, dtype=np.bool_),
        np.ascontiguousarray(measured_range, dtype=np.float64),
        np.ascontiguousarray(measured_bearing, dtype=np.float64),
        range_var,
        bearing_var,
        params,
        kind,
        pair_next,
        total,
    )
    return total
