"""TorchRL modules: the paper's mixed exploration (Algorithm 3); a planner teacher in the
collector; several policies flown as one."""
from uav_torchrl.modules.mixed_exploration import MixedExploration
from uav_torchrl.modules.policy_ensemble import ENSEMBLE_COMBINES, PolicyEnsemble
from uav_torchrl.modules.teacher_mix import TEACHER_KEY, TeacherMix

__all__ = ["MixedExploration", "TeacherMix", "TEACHER_KEY", "PolicyEnsemble", "ENSEMBLE_COMBINES"]
