"""Where the tests look for data the project does not ship: real recordings and a real
segmentation model. ``$SEMLOC_REALDATA`` and ``$SEMLOC_MODELS`` name the folders; without
them the tests look in a ``shared`` folder beside the repository. Tests that need them skip,
with the path in the reason, when they are absent."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_SHARED = REPO.parent / "shared"
REALDATA = Path(os.environ.get("SEMLOC_REALDATA", _SHARED / "realdata"))
MODELS = Path(os.environ.get("SEMLOC_MODELS", _SHARED / "models"))
TUM = REALDATA / "tum-fr1-rpy"
RTAB = REALDATA / "rtabmap-rgbd"
ADE20K_TFLITE = MODELS / "ade20k-deeplabv3-mobilenetv2" / "model.tflite"
