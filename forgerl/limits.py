"""The bounds of every number a user passes to ``forgerl``, checked once, at the edge, before any work.

Each bound is one a run on a workstation can meet (memory and time); past it the command is refused with
the limit named instead of allocating terabytes or running for days. The README's "Limits" table lists
them; change them here only.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from forgerl.errors import InputError

MAX_SEED = 2**32 - 1
"""Seeds are 32-bit words (the surface seeds drawn from a run seed are uint32 too)."""

MAX_EPISODES = 100_000
"""Rollouts of one dataset or benchmark: ≈ 80 h of cylinder FE on two workers, and the plan stays a few MB."""

MAX_SURFACES = 100_000
"""Surfaces of ``surface-stats``: ≈ 70 min at 40 ms each."""

MAX_REPEATS = 100
"""Timed episodes of ``bench fe``."""

MAX_SCALES = 100
"""λ_global values (one FE episode each) in ``evaluate --scales``."""

DIE_VELOCITY_RANGE_MM_S = (5e-4, 2.0)
"""``simulate --velocity`` (mm/s per die). Below: a stroke needs ≥ 35,000 intervals on the bone. Above:
every 1 s interval holds v/v0 FE steps (paper Eq. 19), ≈ 400 at 2 mm/s; 1e9 mm/s would need 1.4 TiB. The
material model covers 0.0013 … 0.05 1/s, i.e. at most ≈ 1.1 mm/s on the bone's half height."""

MAX_MESH_DIVISIONS = 200
"""Elements along one direction of an FE mesh."""

MAX_MESH_ELEMENTS = 20_000
"""Elements of an FE mesh: the banded tangent of 200 × 100 elements takes ≈ 0.4 GB."""

MIN_MESH = {"cylinder": (2, 2), "bone": (3, 1)}
"""Fewest elements (first, second direction) an FE model is built from: a cylinder needs a centre element
apart from the die edge; the bone one element each in shaft, transition and base."""

COARSE_MESH_DIVISIONS = 4
"""Below this many elements in a direction a mesh runs, with a warning: its figures are far from converged."""


def parse_int(text: str, lo: int, hi: int | None, option: str = "") -> int:
    """An integer lo … hi (hi None: no upper bound) from text; InputError naming the value and the range."""
    allowed = f"an integer ≥ {lo}" if hi is None else f"an integer {lo} … {hi}"
    try:
        value = int(text.strip())
    except ValueError:
        raise InputError(f"{option + ' ' if option else ''}{text!r} is not allowed; it must be {allowed}") from None
    if value < lo or (hi is not None and value > hi):
        raise InputError(f"{option + ' ' if option else ''}{value} is not allowed; it must be {allowed}")
    return value


def int_option(lo: int, hi: int | None) -> Callable[[str], int]:
    """An argparse ``type`` for integers lo … hi: argparse then refuses a bad value with the range named."""

    def convert(text: str) -> int:
        try:
            return parse_int(text, lo, hi)
        except InputError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    convert.__name__ = "integer"
    return convert


seed_option = int_option(0, MAX_SEED)
"""``--seed`` of every subcommand."""


def check_program_velocity(velocity_mm_s: float) -> float:
    """The die velocity of a constant-velocity program (``--velocity``) within ``DIE_VELOCITY_RANGE_MM_S``."""
    lo, hi = DIE_VELOCITY_RANGE_MM_S
    if not (isinstance(velocity_mm_s, (int, float)) and math.isfinite(velocity_mm_s) and lo <= velocity_mm_s <= hi):
        raise InputError(f"die velocity {velocity_mm_s!r} mm/s of constant-velocity is not allowed; it must lie in "
                         f"{lo:g} … {hi:g} mm/s")
    return float(velocity_mm_s)


def check_mesh(geometry: str, mesh: str, model: str | None = None) -> str:
    """An FE mesh ``NRxNZ`` of a geometry (``ALONGxWIDTHxTHROUGH`` for the 3D bone, its default model) in its
    canonical form; refused outside ``MIN_MESH`` … ``MAX_MESH_DIVISIONS`` / ``MAX_MESH_ELEMENTS`` with the
    limit named, before anything is allocated."""
    from forgerl.fe.mesh import parse_mesh_size
    from forgerl.fe.process import MODEL_3D, check_model

    if check_model(geometry, model) == MODEL_3D:
        from forgerl.fe.hex_mesh import DEFAULT_BONE_3D_MESH, parse_mesh_size_3d

        if isinstance(mesh, str) and mesh.lower().count("x") == 1:
            raise InputError(f"mesh {mesh} has two counts (a 2D mesh), but the {geometry}'s FE model is 3D (mesh "
                             f"ALONGxWIDTHxTHROUGH, e.g. {DEFAULT_BONE_3D_MESH}); the plane-strain section takes "
                             "model=plane-strain (--model plane-strain)")
        along, width, through = parse_mesh_size_3d(mesh)
        lo = MIN_MESH.get(geometry, (1, 1))
        if along < lo[0] or through < lo[1]:
            raise InputError(f"3D mesh {mesh} is too coarse for the {geometry}; it needs at least "
                             f"{lo[0]}x1x{lo[1]} elements")
        if max(along, width, through) > MAX_MESH_DIVISIONS or along * width * through > MAX_MESH_ELEMENTS:
            raise InputError(f"3D mesh {mesh} is too fine; at most {MAX_MESH_DIVISIONS} elements per direction "
                             f"and {MAX_MESH_ELEMENTS} in all")
        return f"{along}x{width}x{through}"
    if mesh.lower().count("x") == 2:
        raise InputError(f"mesh {mesh} has three counts (a 3D mesh); it needs the 3D model "
                         "(model=3d, --model 3d; the bone's default)")
    first, second = parse_mesh_size(mesh)
    lo = MIN_MESH.get(geometry, (1, 1))
    if first < lo[0] or second < lo[1]:
        raise InputError(f"mesh {mesh} is too coarse for the {geometry}; it needs at least {lo[0]}x{lo[1]} elements")
    if max(first, second) > MAX_MESH_DIVISIONS or first * second > MAX_MESH_ELEMENTS:
        raise InputError(f"mesh {mesh} is too fine; at most {MAX_MESH_DIVISIONS} elements per direction and "
                         f"{MAX_MESH_ELEMENTS} in all")
    return f"{first}x{second}"


def coarse_mesh_warning(mesh: str) -> str | None:
    """A warning for a mesh below ``COARSE_MESH_DIVISIONS`` in a direction (so a 2x2 never runs without a
    word), None otherwise or for a mesh that does not parse (its check names that)."""
    from forgerl.fe.hex_mesh import parse_mesh_size_3d
    from forgerl.fe.mesh import parse_mesh_size

    try:
        counts: tuple[int, ...] = parse_mesh_size_3d(mesh) if mesh.lower().count("x") == 2 else parse_mesh_size(mesh)
    except InputError:
        return None
    if min(counts) >= COARSE_MESH_DIVISIONS:
        return None
    return (f"warning: mesh {'x'.join(map(str, counts))} has fewer than {COARSE_MESH_DIVISIONS} elements in a "
            "direction; its figures are far from mesh-converged")


def normal_mesh(geometry: str, mesh: str | None, model: str | None = None) -> str:
    """The FE mesh a run of the geometry actually uses, default filled in, in canonical form, so that two
    configs that differ only in how the mesh was written (``--mesh 20x32`` or none) compare equal."""
    from forgerl.fe.process import mesh_size
    from forgerl.process import geometry_by_name

    return check_mesh(geometry, mesh_size(geometry_by_name(geometry), mesh, model), model)
