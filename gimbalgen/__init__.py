"""gimbalgen: symbolic model, reference controller and code generation for the camera-gimbal
attitude control strategy of Koenigseder, Kemmetmueller and Kugi (Mechatronics 46, 2017)."""
from .params import ParamError, Params, load_params
from .model import GimbalModel

__version__ = "0.1.0"
__all__ = ["ParamError", "Params", "load_params", "GimbalModel", "__version__"]
