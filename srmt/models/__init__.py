"""Policy models: spatial encoder -> core (srmt, rmt, attention, gru, empty) -> actor-critic heads."""

from .config import MODEL_SIZES, ModelConfig
from .cores import CORES, make_core
from .policy import ActorCritic

__all__ = ["CORES", "MODEL_SIZES", "ActorCritic", "ModelConfig", "make_core"]
