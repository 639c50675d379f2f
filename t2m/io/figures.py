"""Figures to files: a matplotlib figure saved atomically (``WS/posegraph.png``, ``WS/summary.png``).

Building a figure stays with the code that knows what to draw
(e.g. :func:`t2m.frontend.graph_report.report_figure`); only the write is here.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from t2m.io.workspace import atomic_write_bytes

__all__ = ["save_figure"]

#: Resolution of saved figures, dots per inch.
FIGURE_DPI = 110


def save_figure(path: str | Path, fig: Any, dpi: int = FIGURE_DPI, format: str = "png") -> None:
    """Render ``fig`` and write it to ``path`` atomically, then close the figure.

    Args:
        path: the output file.
        fig: a ``matplotlib.figure.Figure``.
        dpi: resolution, dots per inch.
        format: the image format matplotlib encodes (``png`` by default, whatever the extension).
    """
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format=format, dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
