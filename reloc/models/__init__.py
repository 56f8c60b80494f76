"""Pose posteriors behind one interface, and the registry that names them (``--method``)."""

from reloc.errors import InputError
from reloc.models.base import PoseNormalization, PosePosterior
from reloc.models.baselines import APRPosePosterior, MDNPosePosterior, WTAPosePosterior
from reloc.models.cvae import CVAEPosePosterior

METHODS: dict[str, type[PosePosterior]] = {
    cls.method: cls for cls in (CVAEPosePosterior, APRPosePosterior, MDNPosePosterior, WTAPosePosterior)
}


def build_model(method: str, cfg, normalization: PoseNormalization) -> PosePosterior:
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(sorted(METHODS))}")
    return METHODS[method](cfg, normalization)


__all__ = ["METHODS", "build_model", "PosePosterior", "PoseNormalization", "CVAEPosePosterior",
           "APRPosePosterior", "MDNPosePosterior", "WTAPosePosterior"]
