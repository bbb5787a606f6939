"""Subcommands of the material stage: ``surface``, ``surface-stats`` and ``profile``."""

from __future__ import annotations

import argparse

from forgerl.cli import Command, Figures
from forgerl.limits import MAX_SURFACES, int_option
from forgerl.paths import check_output_folder, path_option, save
from forgerl.process import INITIAL_STRAIN_RATE, geometry_by_name


def _configure_surface(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scale", type=float, help="fix λ_global (0.785 … 1.445); drawn from the seed otherwise")
    p.add_argument("--strain-max", type=float, default=0.8, help="largest true strain (0.8 cylinder, 1.6 bone)")
    p.add_argument("--plot", type=path_option, metavar="DIR", help="write Figs. 4, 9 and 10 as PNGs into DIR")
    p.add_argument("--material", type=path_option, metavar="FILE", help="parameter file (default: the calibrated set)")


def _run_surface(args: argparse.Namespace) -> Figures:
    from forgerl.material.material import load_parameters
    from forgerl.material.surface import TEST_RATES, base_surface, synthetic_surface

    check_output_folder(args.plot, "--plot")
    material = load_parameters(args.material)
    surface = synthetic_surface(args.seed, scale=args.scale, strain_max=args.strain_max, material=material)
    figures: Figures = {
        "seed": args.seed,
        "global_scale": surface.global_scale,
        "peak_stress_mpa": {f"{r:g}": surface.peak_stress(r) for r in TEST_RATES},
        "parameters": surface.parameters,
    }
    if args.plot:
        from forgerl.material import plots
        from forgerl.material.profiles import constant_peak_stress_path

        scales = (0.95, 1.06, 1.17, 1.28)
        same_roughness = [
            synthetic_surface(args.seed, scale=s, strain_max=args.strain_max, material=material) for s in scales
        ]
        save(figures, "plots", "--plot", lambda: [
            str(plots.plot_surface(surface, constant_peak_stress_path(surface), args.plot / "fig04_surface.png")),
            str(plots.plot_layers(surface, args.plot / "fig09_layers.png")),
            str(plots.plot_flow_curves(same_roughness, base_surface(args.strain_max, 1.115, material=material),
                                       args.plot / "fig10_flow_curves.png")),
        ])
    return figures


def _configure_surface_stats(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int_option(1, MAX_SURFACES), default=1000,
                   help=f"number of surfaces, 1 … {MAX_SURFACES} (default 1000)")
    p.add_argument("--plot", type=path_option, metavar="DIR", help="write the histograms of Fig. 11 into DIR")


def _run_surface_stats(args: argparse.Namespace) -> Figures:
    from forgerl.material.surface_stats import surface_statistics

    check_output_folder(args.plot, "--plot")
    stats = surface_statistics(args.n, args.seed, progress=not args.json)
    figures = stats.figures()
    if args.plot:
        from forgerl.material.plots import plot_peak_histograms

        save(figures, "plots", "--plot", lambda: [str(plot_peak_histograms(
            stats.peak_stress_mpa, stats.base_peak_mpa, args.plot / "fig11_peak_histograms.png"))])
    return figures


def _configure_profile(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geometry", default="cylinder", help="cylinder or bone")
    p.add_argument("--plot", type=path_option, metavar="DIR", help="write Fig. 5 (cylinder) or Fig. 7 (bone) into DIR")


def _run_profile(args: argparse.Namespace) -> Figures:
    from forgerl.material.profiles import (
        FixedProfile,
        LogisticProfile,
        ResetProfile,
        constant_peak_stress_path,
        fixed_profile,
        reference_logistic,
    )
    from forgerl.material.surface import base_surface

    geometry = geometry_by_name(args.geometry)
    check_output_folder(args.plot, "--plot")
    profile = fixed_profile(geometry)
    logistic = reference_logistic()
    figures: Figures = {
        "geometry": geometry.name,
        "final_strain": geometry.final_strain,
        "time_s": profile.processing_time_s,
        "constant_rate_time_s": geometry.final_strain / INITIAL_STRAIN_RATE,
        "logistic": {"L": logistic.L, "k": logistic.k, "e0": logistic.e0},
        "initial_die_velocity_mm_s": float(profile.die_velocity_at_time(0.0)),
    }
    if geometry.name == "cylinder":
        path = constant_peak_stress_path(base_surface(geometry.final_strain))
        figures["constant_peak_stress_path_time_s"] = path.time_s()
        figures["path_max_stress_error_mpa"] = path.max_stress_error_mpa
        figures["held_peak_stress_mpa"] = path.peak_stress_mpa
        if args.plot:
            from forgerl.material.plots import plot_cylinder_profile

            save(figures, "plots", "--plot",
                 lambda: [str(plot_cylinder_profile(path, profile, args.plot / "fig05_cylinder_profile.png"))])
        return figures
    plain = LogisticProfile(logistic.L, logistic.k, logistic.e0, geometry.final_strain)
    without_reset = FixedProfile(plain, geometry)
    figures["time_without_reset_s"] = without_reset.processing_time_s
    # The paper quotes its bone times to strain 1.6; the stroke (44 -> 8.9866 mm) ends at 1.588.
    figures["time_to_strain_1_6_s"] = ResetProfile(logistic, final_strain=1.6).processing_time_s
    figures["time_without_reset_to_strain_1_6_s"] = float(plain.time_at_strain(1.6))
    if args.plot:
        from forgerl.material.plots import plot_bone_profile

        save(figures, "plots", "--plot",
             lambda: [str(plot_bone_profile(profile, without_reset, args.plot / "fig07_bone_profile.png"))])
    return figures


COMMANDS: list[Command] = [
    Command("surface", "one synthetic flow-stress surface: peak stresses at the test rates", _configure_surface,
            _run_surface),
    Command("surface-stats", "statistics of many surfaces: peak-stress quantiles and ΔP-correlation",
            _configure_surface_stats, _run_surface_stats),
    Command("profile", "the fixed acceleration profile of a geometry (SPEC §3)", _configure_profile, _run_profile),
]
