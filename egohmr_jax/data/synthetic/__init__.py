"""The synthetic egocentric benchmark: procedural motion, a head-mounted fisheye rig, a
numpy/OpenCV renderer, the generator and a random-access reader.

    from egohmr_jax.data.synthetic import ACTIONS, SynthConfig, generate, SyntheticSource
    generate(SynthConfig(frames_train=2000), "data/synth", workers=2)
    source = SyntheticSource("data/synth", "train")   # len(source), source[i] -> record

Nothing here imports jax at import time (the render workers stay light); ``generate`` uses
the SMPL kernel when it runs. ``synthetic.generate`` is the function (it shadows the module of the same name; reach the
module with ``importlib.import_module("egohmr_jax.data.synthetic.generate")``).
"""

from .dataset import SyntheticDataError, SyntheticSource
from .generate import GENERATOR_VERSION, RenderConfig, SynthConfig, generate, write_contact_sheet
from .motion import ACTIONS

__all__ = [
    "ACTIONS",
    "GENERATOR_VERSION",
    "RenderConfig",
    "SynthConfig",
    "SyntheticDataError",
    "SyntheticSource",
    "generate",
    "write_contact_sheet",
]
