"""lavctl: control design for a legged aerial vehicle that steers by moving its CoG.

Scripts start from :func:`load_vehicle`::

    import numpy as np
    import lavctl

    vehicle = lavctl.load_vehicle("models/prototype.toml")
    vehicle.cog(np.zeros((2, 4)))      # 3-D CoG in the body frame, m
    vehicle.hover_trim().speed_rpm     # rotor speeds that hold hover

Conventions (frames, angle order, leg mirror signs) are in
:mod:`lavctl.conventions`.
"""

from .conventions import AXES, JOINTS, LEGS
from .errors import LavctlError, ModelFileError
from .params import VehicleParams, load_params
from .vehicle import HoverTrim, Vehicle, builtin_models, load_vehicle

__version__ = "0.1.0"

__all__ = [
    "AXES",
    "JOINTS",
    "LEGS",
    "HoverTrim",
    "LavctlError",
    "ModelFileError",
    "Vehicle",
    "VehicleParams",
    "builtin_models",
    "load_params",
    "load_vehicle",
]
