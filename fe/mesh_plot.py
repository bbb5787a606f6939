"""Figures of one FE run: the deformed mesh coloured by an element field (paper Figs. 13–14) and the
force–displacement curve.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` (rendered by Agg when saved), never through
``pyplot``, so plotting works without a display and leaves no global figure state behind in long runs.
"""

from __future__ import annotations

from os import PathLike

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from mpl_toolkits.axes_grid1 import make_axes_locatable

from forgerl.fe.mesh import Mesh

_DPI = 150
_DIE_COLOUR = "0.25"
_EDGE_COLOUR = (0.0, 0.0, 0.0, 0.35)
_HIGHLIGHT_COLOUR = "tab:red"  # stands out against every viridis colour, like the paper's green on red and blue


def plot_deformed_mesh(
    mesh: Mesh,
    displaced_nodes: np.ndarray,
    element_values: np.ndarray,
    path: str | PathLike[str],
    *,
    title: str = "",
    label: str = "equivalent plastic strain",
    die_height_mm: float | None = None,
    mirror: bool = True,
    highlight: np.ndarray | None = None,
) -> None:
    """Save a PNG of the deformed quads coloured by one value per element.

    :param mesh: the mesh (its connectivity and ``axisymmetric`` flag are used).
    :param displaced_nodes: (n, 2) current node coordinates (x, z) in mm, i.e. reference plus displacement.
    :param element_values: (m,) one value per element (e.g. equivalent plastic strain, or stress in MPa).
    :param path: the PNG file to write.
    :param title: figure title.
    :param label: colour-bar label, with its unit if it has one.
    :param die_height_mm: current z of the top die's face (mm); drawn as a dark bar resting on it if given.
    :param mirror: also draw the mirror image about x = 0, so the picture shows the half section across the
        whole width (the axis of the cylinder, the mid-length of the bone) as the paper's figures do.
    :param highlight: element ids outlined in red: the chosen element or groups whose stress is measured
        (the paper's green elements in Figs. 13–14).
    :raises ValueError: if the arrays do not match the mesh or a highlighted id is not an element.
    """
    nodes = np.asarray(displaced_nodes, dtype=np.float64)
    values = np.asarray(element_values, dtype=np.float64)
    if nodes.shape != (mesh.n_nodes, 2):
        raise ValueError(f"displaced_nodes has shape {nodes.shape}; the mesh needs ({mesh.n_nodes}, 2)")
    if values.shape != (mesh.n_elements,):
        raise ValueError(f"element_values has shape {values.shape}; the mesh needs ({mesh.n_elements},)")
    marked = np.zeros(0, np.int64) if highlight is None else np.asarray(highlight, dtype=np.int64).ravel()
    if np.any((marked < 0) | (marked >= mesh.n_elements)):
        raise ValueError(f"highlighted elements {marked} are not all in the mesh (0 … {mesh.n_elements - 1})")

    quads = nodes[mesh.elements]
    marked_quads = quads[marked]
    if mirror:
        mirrored = quads[:, ::-1].copy()  # reversed corner order keeps the mirrored quads counter-clockwise
        mirrored[..., 0] *= -1.0
        quads = np.concatenate([quads, mirrored])
        values = np.concatenate([values, values])
        marked_quads = np.concatenate([marked_quads, mirrored[marked]])

    # A part pressed flat (the bone's section ends ≈ 57× longer than high) is a line at true scale:
    # draw z stretched by a round factor until the part is at least 1:12, and say so on the axis.
    true_aspect = np.ptp(quads[..., 1]) / max(float(np.ptp(quads[..., 0])), 1e-12)
    exaggeration = next((f for f in (1, 2, 5, 10, 20, 50) if true_aspect * f >= 1.0 / 12.0), 50)
    quads = quads * np.array([1.0, exaggeration])
    marked_quads = marked_quads * np.array([1.0, exaggeration])
    if die_height_mm is not None:
        die_height_mm *= exaggeration

    x_min, x_max = float(quads[..., 0].min()), float(quads[..., 0].max())
    z_min, z_max = float(quads[..., 1].min()), float(quads[..., 1].max())
    width, height = x_max - x_min, z_max - z_min
    # Pads in proportion to each extent: a wide, flat part (the pressed bone) keeps a tight vertical frame.
    x_pad = 0.04 * width if width > 0 else 1.0
    z_pad = 0.08 * height if height > 0 else 1.0
    # The die is a bar whose lower edge is its face, so it never hides the part's top row of elements.
    die_thickness = min(0.5 * x_pad, z_pad)
    if die_height_mm is not None:
        z_max = max(z_max, die_height_mm + die_thickness)
    # Size the figure to the part's aspect ratio so that equal axes do not leave wide empty margins.
    aspect = (z_max - z_min + 3.0 * z_pad) / (width + 2.0 * x_pad)
    fig_width = 9.0 if aspect >= 0.1 else 13.0  # a flat part gets a wider picture to stay readable
    fig = Figure(figsize=(fig_width, float(np.clip(fig_width * aspect * 0.85 + 1.2, 2.4, 9.0))), dpi=_DPI)
    ax = fig.add_subplot()

    finite = values[np.isfinite(values)]
    v_min = float(finite.min()) if finite.size else 0.0
    v_max = float(finite.max()) if finite.size else 1.0
    if v_max <= v_min:
        # A uniform field (e.g. the undeformed mesh) still needs a colour range: [0, 1] for zero, ±5 % else.
        v_min, v_max = (0.0, 1.0) if v_min == 0.0 else (v_min - 0.05 * abs(v_min), v_min + 0.05 * abs(v_min))
    # Thin, translucent edges show the element shapes; where the elements are drawn smaller than ~1.5 pt
    # (a fine mesh pressed flat) edges would only darken the colours, so they are left out. No pixel
    # snapping: it rounds near-parallel edges of small elements into dark moiré bands.
    points_per_mm = 0.8 * fig_width * 72.0 / (width + 2.0 * x_pad)
    edge_lengths = np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=2)
    small_side_pt = float(np.median(edge_lengths.min(axis=1))) * points_per_mm
    patches = PolyCollection(quads, array=values, cmap="viridis", snap=False,
                             edgecolors=_EDGE_COLOUR if small_side_pt >= 1.5 else "face",
                             linewidths=0.3)
    patches.set_clim(v_min, v_max)
    ax.add_collection(patches)
    if marked_quads.size:
        ax.add_collection(PolyCollection(marked_quads, facecolors="none", edgecolors=_HIGHLIGHT_COLOUR,
                                         linewidths=1.2, zorder=3))

    if die_height_mm is not None:
        ax.fill_between([x_min - x_pad, x_max + x_pad], die_height_mm, die_height_mm + die_thickness,
                        color=_DIE_COLOUR, linewidth=0.0)
    if mirror:
        # Behind the elements: the plane shows only outside the part and does not streak the field.
        ax.axvline(0.0, color="0.5", linewidth=0.8, linestyle=(0, (4, 3)), zorder=0.5)

    ax.set_xlim(x_min - x_pad, x_max + x_pad)
    ax.set_ylim(z_min - z_pad, z_max + 2.0 * z_pad)
    ax.set_aspect("equal")
    ax.set_xlabel("r (mm)" if mesh.axisymmetric else "x (mm)")
    if exaggeration == 1:
        ax.set_ylabel("z (mm)")
    else:
        ax.set_ylabel(f"z (mm, drawn ×{exaggeration})")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda z, _: f"{z / exaggeration:g}"))
    if title:
        ax.set_title(title)
    # An axes appended to the equal-aspect axes keeps the colour bar exactly as long as the part's picture:
    # beside it, or below it for a flat part (a pressed bone), where a side bar would be too short to read.
    divider = make_axes_locatable(ax)
    if aspect < 0.3:
        cax = divider.append_axes("bottom", size=0.1, pad=0.5)
        colorbar = fig.colorbar(patches, cax=cax, orientation="horizontal")
    else:
        colorbar = fig.colorbar(patches, cax=divider.append_axes("right", size="2.5%", pad=0.12))
    colorbar.set_label(label)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")


def plot_force_displacement(
    displacement_mm: np.ndarray,
    force_n: np.ndarray,
    path: str | PathLike[str],
    *,
    title: str = "",
) -> None:
    """Save a PNG of the die force (drawn in kN) over the die displacement (mm).

    :param displacement_mm: (k,) die displacement (mm), full part.
    :param force_n: (k,) die force (N), full part.
    :param path: the PNG file to write.
    :param title: figure title.
    :raises ValueError: if the arrays are not 1D of equal length.
    """
    d = np.asarray(displacement_mm, dtype=np.float64)
    f = np.asarray(force_n, dtype=np.float64)
    if d.ndim != 1 or d.shape != f.shape:
        raise ValueError(f"displacement_mm {d.shape} and force_n {f.shape} must be 1D of equal length")
    fig = Figure(figsize=(6.4, 4.2), dpi=_DPI)
    ax = fig.add_subplot()
    ax.plot(d, f / 1000.0, color="tab:blue", linewidth=1.8)
    ax.set_xlabel("die displacement (mm)")
    ax.set_ylabel("die force (kN)")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, linewidth=0.5, alpha=0.5)
    if title:
        ax.set_title(title)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
