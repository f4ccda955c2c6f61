"""The procedural synthetic world: a town, a camera rig + LiDAR, sessions, rendered into the place
dataset format (``bevpr.data.format``). Entry points: :func:`prepare_synthetic` (``python -m
bevpr.prepare data=synthetic``) and :func:`ensure_synthetic` (the DataModule). See docs/synthetic.md.
"""

from bevpr.data.synthetic.cache import dataset_dir, dataset_key, session_key, synthetic_config
from bevpr.data.synthetic.rigs import PRESETS as RIG_PRESETS
from bevpr.data.synthetic.rigs import build_rig
from bevpr.data.synthetic.store import ensure_synthetic, prepare_synthetic

__all__ = [
    "prepare_synthetic",
    "ensure_synthetic",
    "synthetic_config",
    "dataset_key",
    "session_key",
    "dataset_dir",
    "build_rig",
    "RIG_PRESETS",
]
