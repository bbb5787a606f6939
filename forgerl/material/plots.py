"""Figures of the material stage: paper Figs. 4, 5, 7, 9, 10 and 11."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from forgerl.material.profiles import ConstantPeakStressPath, FixedProfile, LogisticProfile  # noqa: E402
from forgerl.material.surface import TEST_RATES, FlowStressSurface  # noqa: E402
from forgerl.process import INITIAL_STRAIN_RATE  # noqa: E402

RATE_COLOURS = ("tab:blue", "tab:green", "tab:orange", "tab:red")


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_surface(surface: FlowStressSurface, path_on_surface: ConstantPeakStressPath, out: Path) -> Path:
    """Fig. 4: the flow-stress surface over strain and log rate, with the constant-peak-stress path."""
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    e_step = max(1, surface.strain.size // 120)
    r_step = max(1, surface.strain_rate.size // 60)
    strain = surface.strain[::e_step]
    rate = surface.strain_rate[::r_step]
    stress = surface.stress_mpa[::e_step, ::r_step]
    x, y = np.meshgrid(strain, np.log10(rate), indexing="ij")
    ax.plot_surface(x, y, stress, cmap="viridis", linewidth=0, antialiased=True, alpha=0.9)
    for r in TEST_RATES:
        ax.plot(surface.strain, np.full(surface.strain.size, np.log10(r)), surface.flow_stress(surface.strain, r),
                color="k", lw=1.0)
    inside = path_on_surface.strain_rate <= surface.strain_rate[-1]
    ax.plot(path_on_surface.strain[inside], np.log10(path_on_surface.strain_rate[inside]),
            np.full(inside.sum(), path_on_surface.peak_stress_mpa), "k:", lw=2.0, label="constant-peak-stress path")
    ax.set_xlabel("true strain")
    ax.set_ylabel("log10 strain rate (1/s)")
    ax.set_zlabel("flow stress (MPa)")
    ax.set_title(f"flow-stress surface, λ_global = {surface.global_scale:.4f}")
    ax.legend(loc="upper right")
    return _save(fig, out)


def plot_layers(surface: FlowStressSurface, out: Path) -> Path:
    """Fig. 9: the three Gaussian rough layers of one surface."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    log_rate = np.log10(surface.strain_rate)
    extent = (log_rate[0], log_rate[-1], surface.strain[0], surface.strain[-1])
    titles = ("layer 1: softening level (cl = {:.2f})", "layer 2: large-scale oscillations (cl = {:.2f})",
              "layer 3: small-scale roughness (cl = {:.2f})")
    for i, (ax, layer, title) in enumerate(zip(axes, surface.layers, titles)):
        im = ax.imshow(layer, origin="lower", aspect="auto", extent=extent, cmap="coolwarm")
        ax.set_title(title.format(surface.parameters[f"cl_{i + 1}"]), fontsize=10)
        ax.set_xlabel("log10 strain rate (1/s)")
        ax.set_ylabel("true strain")
        fig.colorbar(im, ax=ax, shrink=0.85)
    return _save(fig, out)


def plot_flow_curves(surfaces: list[FlowStressSurface], base: FlowStressSurface, out: Path) -> Path:
    """Fig. 10: flow curves at the four test rates, synthetic surfaces against the base model."""
    fig, axes = plt.subplots(1, 4, figsize=(15, 4), sharex=True)
    for ax, rate, colour in zip(axes, TEST_RATES, RATE_COLOURS):
        for s in surfaces:
            ax.plot(s.strain, s.flow_stress(s.strain, rate), color=colour, lw=1.0, alpha=0.8)
        ax.plot(base.strain, base.flow_stress(base.strain, rate), "k--", lw=1.2, label="base model × 1.115")
        ax.set_title(f"{rate:g} 1/s")
        ax.set_xlabel("true strain")
    axes[0].set_ylabel("flow stress (MPa)")
    axes[0].legend()
    return _save(fig, out)


def plot_peak_histograms(peaks: np.ndarray, base_peaks: np.ndarray, out: Path) -> Path:
    """Fig. 11b: histograms of the peak stresses of many surfaces, base model as vertical lines."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for column, base, rate, colour in zip(peaks.T, base_peaks, TEST_RATES, RATE_COLOURS):
        ax.hist(column, bins=40, color=colour, alpha=0.6, label=f"{rate:g} 1/s")
        ax.axvline(base, color="k", lw=1.2)
    ax.set_xlabel("peak stress (MPa)")
    ax.set_ylabel("surfaces")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count: no ticks at 0.5 surfaces
    ax.set_title(f"peak stresses of {peaks.shape[0]} synthetic surfaces (lines: base model × 1.115)")
    ax.legend()
    return _save(fig, out)


def plot_cylinder_profile(path: ConstantPeakStressPath, profile: FixedProfile, out: Path) -> Path:
    """Fig. 5: (a) the constant-peak-stress path and its logistic fit; (b) die velocity over time."""
    assert isinstance(profile.rate_profile, LogisticProfile)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    a.plot(path.strain, path.strain_rate, "k:", lw=2, label="constant-peak-stress path")
    a.plot(path.strain, profile.rate_profile.strain_rate(path.strain), "tab:red", label="logistic fit")
    a.set_xlabel("true strain")
    a.set_ylabel("strain rate (1/s)")
    a.legend()
    t = np.linspace(0.0, profile.processing_time_s, 400)
    b.plot(t, profile.die_velocity_at_time(t), "tab:red", label=f"accelerated ({profile.processing_time_s:.0f} s)")
    h0 = profile.geometry.half_height_mm
    t_const = profile.geometry.final_strain / INITIAL_STRAIN_RATE
    tc = np.linspace(0.0, t_const, 400)
    b.plot(tc, h0 * np.exp(-INITIAL_STRAIN_RATE * tc) * INITIAL_STRAIN_RATE, "k",
           label=f"constant 0.0013 1/s ({t_const:.0f} s)")
    b.set_xlabel("time (s)")
    b.set_ylabel("die velocity (mm/s)")
    b.legend()
    return _save(fig, out)


def plot_bone_profile(profile: FixedProfile, without_reset: FixedProfile, out: Path) -> Path:
    """Fig. 7: the bone profile with the reset against the plain logistic: rate and die velocity."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    e = np.linspace(0.0, profile.geometry.final_strain, 800)
    a.plot(e, profile.rate_profile.strain_rate(e), "tab:red", label="with reset")
    a.plot(e, without_reset.rate_profile.strain_rate(e), "k:", label="without reset")
    a.set_xlabel("global true strain")
    a.set_ylabel("strain rate (1/s)")
    a.legend()
    for p, style, label in ((profile, "tab:red", "with reset"), (without_reset, "k:", "without reset")):
        t = np.linspace(0.0, p.processing_time_s, 600)
        b.plot(t, p.die_velocity_at_time(t), style, label=f"{label} ({p.processing_time_s:.0f} s)")
    b.set_xlabel("time (s)")
    b.set_ylabel("die velocity (mm/s)")
    b.legend()
    return _save(fig, out)
