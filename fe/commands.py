"""Subcommands of the FE stage: ``simulate``."""

from __future__ import annotations

import argparse
from typing import Any

from forgerl.cli import (
    Command,
    Figures,
    add_backend_arguments,
    add_controller_arguments,
    backend_from_args,
    controller_from_args,
)
from forgerl.errors import InputError
from forgerl.paths import check_output_file, check_output_folder, path_option, save
from forgerl.process import GEOMETRIES, geometry_by_name

# The FE's own flags, each short for one keyword argument of the backend factory (``forgerl.fe.process.fe_process``).
_FE_FLAGS = {
    "friction": "friction",
    "youngs_modulus": "youngs_modulus_mpa",
    "poisson": "poisson",
    "element": "chosen_element",
    "flow_curve": "flow_curve",
    "model": "model",
    "slip_velocity": "slip_velocity_mm_s",
    "width": "bone_depth_mm",
}


def _configure_simulate(p: argparse.ArgumentParser) -> None:
    from forgerl.fe.simulate import CSV_COLUMNS

    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    add_controller_arguments(p)
    p.add_argument("--velocity", type=float, metavar="MM_S",
                   help="short for --controller-arg velocity_mm_s=MM_S of constant-velocity (mm/s per die)")
    p.add_argument("--press-limit", action="store_true",
                   help="clip |Δv| per interval to the geometry's press limit (off: the programs set v directly)")
    p.add_argument("--scale", type=float, help="fix λ_global of the surface; drawn from the seed otherwise")
    add_backend_arguments(p)
    p.add_argument("--friction", type=float, metavar="MU", help="Coulomb friction μ (default 0.1)")
    p.add_argument("--E", type=float, dest="youngs_modulus", metavar="MPA",
                   help="Young's modulus (MPa; default: the parameter file's)")
    p.add_argument("--nu", type=float, dest="poisson", help="Poisson's ratio (default: the parameter file's)")
    p.add_argument("--element", type=int, metavar="ID",
                   help="cylinder: id of the element whose σ is measured (default: the one at the centre)")
    p.add_argument("--flow-curve", metavar="CSV",
                   help="rate-independent flow curve (plastic strain, stress MPa) that replaces the surface")
    p.add_argument("--model", choices=("axisymmetric", "plane-strain", "3d"),
                   help="FE model: the cylinder is axisymmetric; the bone's 1/8 3D hexahedral model (default; mesh "
                        "ALONGxWIDTHxTHROUGH, default 24x4x4) or its plane-strain section (mesh 96x16)")
    p.add_argument("--width", type=float, metavar="MM",
                   help="bone: width (depth) of the full part in mm (default 40; the 3D model's width, the 2D "
                        "section's force scale)")
    p.add_argument("--slip-velocity", type=float, metavar="MM_S",
                   help="friction regularisation as a fixed slip velocity in mm/s (default: 3D 1 %% of the initial "
                        "die velocity; 2D 1 %% of each increment's die travel)")
    p.add_argument("--csv", type=path_option, metavar="FILE",
                   help=f"write one row per interval: {', '.join(CSV_COLUMNS)}")
    p.add_argument("--plot", type=path_option, metavar="DIR",
                   help="write the deformed mesh coloured by ε̄p (Figs. 13–14) and force–displacement into DIR")
    p.add_argument("--vtk", type=path_option, metavar="DIR",
                   help="write a ParaView series into DIR: one VTU per interval (ε̄p, von Mises stress, strain "
                        "rate, contact pressure, displacement) and a .pvd over them")


def _simulate_kwargs(args: argparse.Namespace) -> tuple[str, dict[str, Any], str, dict[str, Any]]:
    """Backend and controller (name, kwargs) of a simulate command line, the FE flags folded in."""
    backend, backend_kwargs = backend_from_args(args, {key: getattr(args, flag) for flag, key in _FE_FLAGS.items()})
    controller, controller_kwargs = controller_from_args(args, {"velocity_mm_s": args.velocity})
    assert controller is not None  # --controller is required
    return backend, backend_kwargs, controller, controller_kwargs


def _run_simulate(args: argparse.Namespace) -> Figures:
    from forgerl.episode import draw_surface
    from forgerl.fe.process import mesh_size
    from forgerl.fe.simulate import plot_simulation, simulate, write_interval_csv
    from forgerl.registry import make_controller, make_process

    geometry = geometry_by_name(args.geometry)
    check_output_file(args.csv, "--csv")
    check_output_folder(args.plot, "--plot")
    check_output_folder(args.vtk, "--vtk")
    backend, backend_kwargs, controller, controller_kwargs = _simulate_kwargs(args)
    replaced = backend_kwargs.get("flow_curve") is not None
    if replaced and args.scale is not None:
        raise InputError(f"--scale {args.scale} has no effect: --flow-curve replaces the surface")
    for flag in ("plot", "vtk"):
        if getattr(args, flag) is not None and backend != "fe":
            raise InputError(f"--{flag} draws the FE mesh; it needs --backend fe, not {backend}")
    process = make_process(geometry, backend, backend_kwargs)
    surface = None if replaced else draw_surface(geometry, args.seed, args.scale)
    series = None
    if args.vtk is not None:
        from forgerl.fe.vtk import VTKSeries

        series = VTKSeries(args.vtk, geometry.name)
    simulation = simulate(process, make_controller(controller, controller_kwargs), surface,
                          press_limit=args.press_limit, progress=not args.json,
                          on_interval=None if series is None else lambda m: series.write(process.solver, m.time_s))
    solver = getattr(getattr(process, "settings", None), "solver", None)
    figures: Figures = {
        "geometry": geometry.name,
        "controller": controller,
        "controller_kwargs": controller_kwargs,
        "backend": backend,
        "backend_kwargs": backend_kwargs,
        "press_limit": args.press_limit,
        "seed": args.seed,
        "global_scale": None if surface is None else surface.global_scale,
        "flow_curve": backend_kwargs.get("flow_curve"),
        "model": getattr(process, "model", None),
        "mesh": backend_kwargs.get("mesh") or (mesh_size(geometry, None, backend_kwargs.get("model"))
                                                if backend == "fe" else None),
        "friction": None if solver is None else solver.friction,
        "youngs_modulus_mpa": None if solver is None else solver.youngs_modulus_mpa,
        "poisson": None if solver is None else solver.poisson,
    }
    figures.update(simulation.figures())
    if hasattr(process, "contact_figures"):
        figures["final_contact"] = process.contact_figures()
    if args.csv is not None:
        save(figures, "csv", "--csv", lambda: str(write_interval_csv(simulation, args.csv)))
    if args.plot is not None:
        save(figures, "plots", "--plot", lambda: plot_simulation(process, simulation, args.plot))
    if series is not None:
        figures["vtk"] = series.paths
    return figures


COMMANDS: list[Command] = [
    Command("simulate", "one FE episode of a controller (velocity program): figures, per-interval CSV, mesh pictures",
            _configure_simulate, _run_simulate),
]
