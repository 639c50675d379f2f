"""t2m: online deformable stereo SLAM for robot-assisted surgery (Track2Map)."""

__version__ = "0.1.0"

from t2m.errors import T2MError  # noqa: E402,F401
