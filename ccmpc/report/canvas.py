"""The figures' canvas: print-readable defaults, a figure not tied to pyplot, and atomic saving
with the config slice embedded as metadata (PNG tEXt, SVG RDF)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib as mpl
from matplotlib.figure import Figure

from ccmpc import __version__, io

__all__ = ["PNG_DPI", "RC", "WIDTH", "figure_metadata", "new_figure", "save_all", "save_figure"]

# Print-readable defaults: 7 in wide (a two-column page), 8-9 pt text, PNG at 200 dpi.
RC = {
    "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 8,
    "xtick.labelsize": 8, "ytick.labelsize": 8, "lines.linewidth": 1.3,
    "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5,
    "svg.fonttype": "none", "svg.hashsalt": "ccmpc", "hatch.linewidth": 0.8,
    "figure.dpi": 100, "savefig.dpi": 200, "pdf.fonttype": 42,
}
WIDTH = 7.0
PNG_DPI = 200


def new_figure(height: float, width: float = WIDTH) -> Figure:
    """A constrained-layout figure not tied to pyplot (garbage collected like any object)."""
    with mpl.rc_context(RC):
        return Figure(figsize=(width, height), layout="constrained")


# ----------------------------------------------------------------------------- saving
def figure_metadata(title: str, context: Mapping, sources: Sequence[str] = ()) -> dict:
    """Metadata embedded in PNG (tEXt) and SVG (RDF): title, producer and the config slice."""
    desc = json.dumps(io.to_jsonable({"config": context, "sources": sorted(map(str, sources))}),
                      separators=(",", ":"), sort_keys=True)
    return {"Title": title, "Description": desc, "Software": f"ccmpc {__version__} matplotlib"}


def save_figure(fig: Figure, path: str | Path, metadata: Mapping[str, str]) -> None:
    """Save ``fig`` to ``path`` (``.png`` or ``.svg``, ``format=`` explicit) atomically."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ("png", "svg"):
        raise ValueError(f"{path}: unsupported figure format {fmt!r} (png or svg)")
    meta = dict(metadata)
    if fmt == "svg":  # SVG metadata uses Dublin Core keys; no date, so reruns are identical
        meta = {"Title": meta.get("Title", ""), "Description": meta.get("Description", ""),
                "Creator": meta.get("Software", f"ccmpc {__version__}"), "Date": None}

    def _write(tmp: Path) -> None:
        with mpl.rc_context(RC):
            fig.savefig(tmp, format=fmt, dpi=PNG_DPI, metadata=meta)

    io.write_atomic(path, _write)


def save_all(fig: Figure, paths: Sequence[str | Path], metadata: Mapping[str, str]) -> None:
    """:func:`save_figure` to every path (e.g. the PNG and the SVG), laid out once: the layout
    engine's positions of the first save are kept for the others (the same picture in every
    format, and the constrained layout, a third of a save, is not solved again)."""
    engine = fig.get_layout_engine()
    try:
        for i, p in enumerate(paths):
            save_figure(fig, p, metadata)
            if i == 0 and engine is not None:
                fig.set_layout_engine("none")  # keeps the axes where the first save put them
    finally:
        if engine is not None:
            fig.set_layout_engine(engine)
