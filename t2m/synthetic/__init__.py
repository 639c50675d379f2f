"""Analytic synthetic stereo scenes with exact ground truth (Open3D ray casting).

* :mod:`t2m.synthetic.texture` — band-limited procedural tissue albedo in material space;
* :mod:`t2m.synthetic.motion` — camera paths (static / moving / intermittent) and
  deformations (none / breathing / tool dent);
* :mod:`t2m.synthetic.scene` — :class:`SyntheticScene`: mesh, rig, rendering, GT tracks;
* :mod:`t2m.synthetic.writer` — :func:`write_sequence`: the StereoMIS layout plus ``gt/``.

See ``docs/synthetic.md``.
"""

from t2m.synthetic.scene import StereoFrame, SyntheticScene, make_rig  # noqa: F401
from t2m.synthetic.writer import SynthResult, write_sequence  # noqa: F401
