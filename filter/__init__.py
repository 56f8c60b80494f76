"""A particle filter over SE(3): pure maths on arrays (no I/O, no reloc, no rerun).

Measurements and proposals are pose SAMPLES given as arrays (R_M33, t_M3), camera-to-world (T_world_cam);
where they come from (a CVAE, a uniform distribution) is the caller's business.
"""

from .errors import FilterError
from .estimate import Hypothesis, cluster_hypotheses
from .measurement import KdeLikelihood, kde_likelihood
from .motion import MotionNoise, predict
from .particle_filter import INJECTION_MODES, FilterConfig, ParticleFilter, ParticleSet, StepResult
from .proposal import draw_from_samples, gaussian_poses, uniform_poses
from .resample import resample_indexes, residual_resample
from .se3 import chordal_mean, compose, make_T, project_to_so3, rotation_angle, se3_exp, se3_log, split_T

__all__ = [
    "FilterError", "FilterConfig", "ParticleFilter", "ParticleSet", "StepResult", "Hypothesis", "MotionNoise",
    "INJECTION_MODES", "uniform_poses", "draw_from_samples", "gaussian_poses", "predict", "kde_likelihood",
    "KdeLikelihood", "cluster_hypotheses", "resample_indexes", "residual_resample", "se3_exp", "se3_log", "make_T",
    "split_T", "compose", "rotation_angle", "chordal_mean", "project_to_so3",
]
