"""The implicit FE solver as a Process (SPEC §5): one 1 s control interval per ``step``.

Interval rule (``forgerl.process.interval_step_ends``, shared with the homogeneous process): FE steps of
``fe_step_length`` (paper Eq. 19), the last one shortened to end the interval or cut where the stroke is
reached; σ and F averaged over the interval's FE steps weighted by their length; v and d reported at the end.
An FE step that does not converge is halved (``SolverSettings.max_cutbacks`` times) before ``FESolverError``
ends the episode.

Full-part scaling (``force_n`` is the force of the full part on one die):

- cylinder: the axisymmetric quarter integrates the full 2π ring of the upper half, so the die force of the
  model is already that of the full part;
- bone, ``model="3d"`` (the default): the 1/8 hexahedral model (``forgerl.fe.hex_mesh``) is
  ``bone_depth_mm`` wide in the full part and touches a quarter of the die (x ≥ 0, y ≥ 0), so the full part's
  force is 4 × its die force;
- bone, ``model="plane-strain"`` (kept for comparison): the plane-strain quarter gives a force per mm of depth
  for half the length; the full part's force is 2 × (quarter force per mm) × ``FESettings.bone_depth_mm``. The
  paper gives no depth: the default is the one of the homogeneous stand-in
  (``forgerl.process.BONE_SECTION.depth``), so both Processes agree. With no spread in width its force is
  ≈ 10× the 3D part's (``forgerl.process.BONE``), so observations of it leave the scale the agents know.

Measured stress σ (SPEC §4): cylinder, the von Mises stress of the element group ``"chosen"`` (default: the
element at the specimen centre; ``FESettings.chosen_element`` picks another); bone, the average von Mises stress
of the ``"base"`` and ``"shaft"`` groups, σ = the larger one.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from forgerl.errors import InputError
from forgerl.fe.mesh import Mesh
from forgerl.fe.solver import Solver, SolverSettings, SolverState
from forgerl.limits import check_mesh
from forgerl.material.yield_table import YieldTable
from forgerl.process import BONE_SECTION, Geometry, Measurement, check_die_velocity, interval_step_ends

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface



AXISYMMETRIC, PLANE_STRAIN, MODEL_3D = "axisymmetric", "plane-strain", "3d"
MODELS = {"cylinder": (AXISYMMETRIC,), "bone": (MODEL_3D, PLANE_STRAIN)}
"""The FE models of each geometry, the default first. The bone's default is the 1/8 3D model, whose force is
the one a press with a part of finite width measures; the plane-strain section stays for comparison."""

SLIP_VELOCITY_FRACTION = 0.01
"""The 3D model's friction regularisation as a fixed slip velocity: this fraction of the geometry's initial
die velocity (bone: 2.86e-4 mm/s). The 2D models' increment-proportional width, 1 % of an increment's die
travel, is the same value at the initial velocity; unlike it, a fixed velocity does not change with the step."""


def check_model(geometry: Geometry | str, model: str | None) -> str:
    """The FE model of a geometry (record or name; None: its default); InputError naming the allowed ones
    otherwise."""
    name = geometry if isinstance(geometry, str) else geometry.name
    allowed = MODELS.get(name, (PLANE_STRAIN,))
    if model is None:
        return allowed[0]
    if model not in allowed:
        raise InputError(f"FE model {model!r} is not available for the {name}; allowed: {', '.join(allowed)}")
    return model


def _default_solver() -> SolverSettings:
    from forgerl.material.material import load_parameters

    material = load_parameters()
    return SolverSettings(youngs_modulus_mpa=material.youngs_modulus_mpa, poisson=material.poisson_ratio)


@dataclass(frozen=True)
class FESettings:
    """Settings of the FE Process.

    :param mesh: cylinder: ``"NRxNZ"``, radial × axial (default 20x32); 3D bone: ``"ALONGxWIDTHxTHROUGH"``
        (default 24x4x4); plane-strain bone: along × through (default 96x16).
        ``None`` takes the geometry's default.
    :param solver: material constants (E, ν from the parameter file), friction μ and numerics.
    :param bone_depth_mm: out-of-plane depth (mm) of the bone for the full-part force.
    :param chosen_element: element id measured on the cylinder instead of the group ``"chosen"``.
    :param flow_curve: a yield table that replaces the episode surface's (``--flow-curve``).
    :param model: the FE model (``MODELS``; None: the geometry's default): the bone's 1/8 ``"3d"``
        hexahedral model or its ``"plane-strain"`` section, whose width (full part) is ``bone_depth_mm``.
    """

    mesh: str | None = None
    solver: SolverSettings = field(default_factory=_default_solver)
    bone_depth_mm: float = BONE_SECTION.depth
    chosen_element: int | None = None
    flow_curve: YieldTable | None = None
    model: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.bone_depth_mm, (int, float)) and math.isfinite(self.bone_depth_mm)
                and self.bone_depth_mm > 0.0):
            raise InputError(f"bone depth (width) {self.bone_depth_mm!r} mm must be > 0")


def mesh_size(geometry: Geometry, mesh: str | None, model: str | None = None) -> str:
    """The mesh size an FE run of this geometry and model uses: ``mesh``, or the default (``NRxNZ`` of the
    geometry record; the 3D bone's ``ALONGxWIDTHxTHROUGH`` ``forgerl.fe.hex_mesh.DEFAULT_BONE_3D_MESH``)."""
    if mesh:
        return mesh
    if check_model(geometry, model) == MODEL_3D:
        from forgerl.fe.hex_mesh import DEFAULT_BONE_3D_MESH

        return DEFAULT_BONE_3D_MESH
    return geometry.default_mesh


def build_mesh(geometry: Geometry, mesh: str | None, model: str | None = None,
               width_mm: float = BONE_SECTION.depth) -> Mesh:
    """The geometry's mesh at this size (None: the default), built by the geometry's builder, or the 1/8
    hexahedral bone of ``width_mm`` for ``model="3d"``."""
    # Bounds first (forgerl.limits), whichever way the mesh came: a 100000x100000 is refused, not allocated.
    size = check_mesh(geometry.name, mesh_size(geometry, mesh, model), check_model(geometry, model))
    if check_model(geometry, model) == MODEL_3D:
        from forgerl.fe.hex_mesh import bone_mesh_3d_of_size

        return bone_mesh_3d_of_size(size, width_mm)  # type: ignore[return-value]
    module, _, function = geometry.mesh_builder.partition(":")
    return getattr(importlib.import_module(module), function)(size)


def fe_process(
    geometry: Geometry,
    mesh: str | None = None,
    friction: float = 0.1,
    youngs_modulus_mpa: float | None = None,
    poisson: float | None = None,
    chosen_element: int | None = None,
    flow_curve: str | None = None,
    bone_depth_mm: float = BONE_SECTION.depth,
    model: str | None = None,
    slip_velocity_mm_s: float | None = None,
) -> FEProcess:
    """The FE Process of the backend registry (``forgerl.registry.BACKENDS["fe"]``), from plain arguments.

    :param geometry: the press set-up.
    :param mesh: ``"NRxNZ"`` (None: the geometry's default).
    :param friction: Coulomb friction μ at the dies.
    :param youngs_modulus_mpa: E (MPa; None: the parameter file's).
    :param poisson: ν (None: the parameter file's).
    :param chosen_element: cylinder: the id of the element whose σ is measured (None: the centre one).
    :param flow_curve: path of a CSV flow curve (plastic strain, stress MPa) that replaces the surface.
    :param bone_depth_mm: out-of-plane depth (mm) of the bone for the full-part force; the 3D bone's width.
    :param model: ``"3d"`` (bone default) or ``"plane-strain"`` for the bone; ``"axisymmetric"`` (cylinder).
    :param slip_velocity_mm_s: friction regularisation as a fixed slip velocity (mm/s; see
        ``SolverSettings``). None: the model's default (2D: 1 % of the increment's die travel; 3D:
        ``SLIP_VELOCITY_FRACTION`` of the initial die velocity).
    """
    from forgerl.material.material import load_parameters
    from forgerl.material.yield_table import load_flow_curve_csv

    material = load_parameters()
    solver = SolverSettings(
        youngs_modulus_mpa=material.youngs_modulus_mpa if youngs_modulus_mpa is None else youngs_modulus_mpa,
        poisson=material.poisson_ratio if poisson is None else poisson,
        friction=friction,
        slip_velocity_mm_s=slip_velocity_mm_s,
    )
    table = None if flow_curve is None else load_flow_curve_csv(flow_curve)
    settings = FESettings(mesh=mesh, solver=solver, bone_depth_mm=bone_depth_mm, chosen_element=chosen_element,
                          flow_curve=table, model=model)
    return FEProcess(geometry, settings)


@dataclass
class FEProcessState:
    """A branch point of an episode: solver state plus the Process's own bookkeeping."""

    solver: SolverState
    table_args: tuple
    velocity_mm_s: float
    done: bool


class FEProcess:
    """The FE Process of the module docstring.

    :param geometry: ``CYLINDER`` or ``BONE``.
    :param settings: mesh, material, friction and numerics.
    """

    def __init__(self, geometry: Geometry, settings: FESettings | None = None) -> None:
        self.geometry = geometry
        self.settings = settings or FESettings()
        self.model = check_model(geometry, self.settings.model)
        self.mesh = build_mesh(geometry, self.settings.mesh, self.model, self.settings.bone_depth_mm)
        self.groups = self._stress_groups()
        placeholder = YieldTable(np.zeros(1), np.zeros(1), np.ones((1, 1)))
        solver = self.settings.solver
        if self.model == MODEL_3D:
            from forgerl.fe.solver3d import Solver3D

            if solver.slip_velocity_mm_s is None:
                solver = dataclasses.replace(
                    solver, slip_velocity_mm_s=SLIP_VELOCITY_FRACTION * geometry.initial_velocity_mm_s)
            self.solver: Solver = Solver3D(self.mesh, placeholder, solver, top_z=geometry.half_height_mm)  # type: ignore[arg-type]
        else:
            self.solver = Solver(self.mesh, placeholder, solver, top_z=geometry.half_height_mm)
        self._velocity = geometry.initial_velocity_mm_s
        self._done = False
        self._ready = False
        self._last_table: tuple[FlowStressSurface, YieldTable] | None = None

    def _stress_groups(self) -> dict[str, np.ndarray]:
        """The measured element groups of the geometry record; ``chosen_element`` replaces a single group."""
        chosen = self.settings.chosen_element
        if chosen is None:
            return {name: self.mesh.groups[name] for name in self.geometry.stress_groups}
        if len(self.geometry.stress_groups) != 1:
            raise InputError(f"chosen element {chosen} applies to a geometry measured at one element, not to "
                             f"{self.geometry.name} (groups {', '.join(self.geometry.stress_groups)})")
        if not 0 <= chosen < self.mesh.n_elements:
            raise InputError(f"chosen element {chosen} is not in the mesh (0 … {self.mesh.n_elements - 1})")
        return {self.geometry.stress_groups[0]: np.array([chosen], np.int64)}

    @property
    def force_scale(self) -> float:
        """Full-part force (N) per unit of the model's die force."""
        if self.model == MODEL_3D:
            return 4.0
        return 1.0 if self.mesh.axisymmetric else 2.0 * self.settings.bone_depth_mm

    def reset(self, surface: FlowStressSurface | None) -> Measurement:
        """Fresh workpiece at d = 0, v = the geometry's initial velocity; the yield table from the surface.

        ``surface`` may be None only when ``FESettings.flow_curve`` replaces it.
        """
        table = self.settings.flow_curve
        if table is None:
            if surface is None:
                raise InputError("reset needs a flow-stress surface unless a flow curve replaces it")
            table = self._surface_table(surface)
        self.solver.reset(table)
        self._velocity = self.geometry.initial_velocity_mm_s
        self._done = False
        self._ready = True
        zeros = {name: 0.0 for name in self.groups}
        return self._measurement(0.0, 0.0, zeros, 0, 0, 0)

    def _surface_table(self, surface: FlowStressSurface) -> YieldTable:
        """The surface's yield table at the solver's E. The last one is kept: building it takes about a tenth of
        a cylinder episode (2,000 × 1,044 flow stresses), and a surface is often run again (the repeats of
        ``bench fe``, the controllers of an evaluation on one test surface). Surfaces are immutable, so the
        same object has the same table."""
        if self._last_table is None or self._last_table[0] is not surface:
            self._last_table = (surface, surface.yield_table(self.settings.solver.youngs_modulus_mpa))
        return self._last_table[1]

    def step(self, die_velocity_mm_s: float) -> Measurement:
        """One control interval at this die velocity (mm/s, > 0).

        :raises InputError: for a velocity that is not a positive finite number.
        :raises FESolverError: when an FE step fails after all cut-backs (the state stays at the last
            converged increment).
        """
        v = die_velocity_mm_s
        check_die_velocity(v)
        if not self._ready:
            raise RuntimeError("reset() must be called before step()")
        if self._done:
            raise RuntimeError("the episode is done: the stroke has been reached")
        ends, reaches_stroke = interval_step_ends(self.geometry, self.solver.state.die_displacement_mm, v)
        lengths = np.diff(ends, prepend=0.0)
        force = np.zeros(lengths.size)
        group_stress = {name: np.zeros(lengths.size) for name in self.groups}
        increments = iterations = cutbacks = 0
        for k, h in enumerate(lengths):
            stats = self.solver.advance(float(h), v)
            increments += stats.increments
            iterations += stats.iterations
            cutbacks += stats.cutbacks
            force[k] = self.solver.die_force() * self.force_scale
            for name, ids in self.groups.items():
                group_stress[name][k] = self.solver.element_stress(ids).mean()
        if reaches_stroke:
            # Land exactly on the stroke whatever the round-off of the summed increments.
            self.solver.state.die_displacement_mm = self.geometry.stroke_mm
            self._done = True
        self._velocity = v
        weights = lengths / lengths.sum()
        averages = {name: float(values @ weights) for name, values in group_stress.items()}
        return self._measurement(float(force @ weights), max(averages.values()), averages, increments,
                                 iterations, cutbacks)

    def _measurement(self, force_n: float, stress_mpa: float, group_stress: dict[str, float], increments: int,
                     iterations: int, cutbacks: int) -> Measurement:
        governing = self.groups[max(group_stress, key=group_stress.__getitem__)]
        state = self.solver.state
        return Measurement(
            time_s=state.time_s,
            force_n=force_n,
            die_velocity_mm_s=self._velocity,
            displacement_mm=state.die_displacement_mm,
            element_stress_mpa=stress_mpa,
            done=self._done,
            info={
                "group_stress_mpa": group_stress,
                "plastic_strain": float(self.solver.element_plastic_strain()[governing].mean()),
                "plastic_strain_rate_per_s": float(self.solver.element_plastic_rate()[governing].mean()),
                "contact_size_mm": self.solver.contact_extent(),
                **({"shaft_contact": self.shaft_in_contact()} if self.geometry.name == "bone" else {}),
                "fe_increments": increments,
                "newton_iterations": iterations,
                "cutbacks": cutbacks,
            },
        )

    def shaft_in_contact(self) -> bool:
        """Bone: whether a node of the shaft's flat top (reference x ≤ the transition start) touches the die."""
        from forgerl.fe.bone_mesh import BoneGeometry

        nodes = self.mesh.nodes[self.mesh.surface_nodes]
        shaft = (nodes[:, 0] <= BoneGeometry().transition_start + 1e-9) & (nodes[:, -1] > 0.0)
        return bool(np.any(self.solver.state.contact_normal[shaft] > 0.0))

    def contact_figures(self) -> dict[str, float | None]:
        """Die contact of the current state, full part: die force (N), contact area (mm²; the model's facet
        shares scaled like the force), mean and peak die pressure (MPa), contact length and width (mm), the
        height between the dies (mm), the mean flow stress σ̄ (volume-weighted von Mises stress of all
        elements, MPa) and a slab estimate of the mean die pressure from it (MPa):

        - axisymmetric: σ̄ (1 + 2μr/(3h)) for the contact radius r (Schey);
        - plane strain: (2/√3) σ̄ (h/(μa)) (exp(μa/h) − 1) for the contact length a (Coulomb friction hill
          integrated without a sticking cap);
        - 3D: σ̄ (1 + μa(3b − a)/(6hb)) for the contact width a ≤ length b (the rectangular slab, valid for
          μa/h ≲ 1).
        """
        solver = self.solver
        pressure = solver.contact_pressure()
        normal = solver.state.contact_normal
        shares = np.divide(normal, pressure, out=np.zeros_like(pressure), where=pressure > 0.0)
        area = float(shares.sum()) * self.force_scale
        force = solver.die_force() * self.force_scale
        touching = self.mesh.surface_nodes[normal > 0.0]
        x = solver.displaced_nodes()
        height = 2.0 * (self.geometry.half_height_mm - solver.state.die_displacement_mm)
        stress = solver.element_stress()
        weights = solver.state.j_centre * (solver.weight.sum(axis=1))
        flow = float(stress @ weights / weights.sum())
        mu = solver.settings.friction
        figures: dict[str, float | None] = {
            "force_n": force, "contact_area_mm2": area, "mean_die_pressure_mpa": force / area if area > 0 else None,
            "max_die_pressure_mpa": float(pressure.max()) if pressure.size else None, "height_mm": height,
            "mean_flow_stress_mpa": flow,
        }
        if touching.size == 0:
            return {**figures, "slab_mean_pressure_mpa": None}
        length = 2.0 * float(x[touching, 0].max())
        if self.model == MODEL_3D:
            width = 2.0 * float(x[touching, 1].max())
            a, b = min(length, width), max(length, width)
            slab = flow * (1.0 + mu * a * (3.0 * b - a) / (6.0 * height * b))
            figures["contact_width_mm"] = width
        elif self.mesh.axisymmetric:
            slab = flow * (1.0 + 2.0 * mu * 0.5 * length / (3.0 * height))
        else:
            ratio = mu * length / height
            slab = 2.0 / math.sqrt(3.0) * flow * (math.expm1(ratio) / ratio if ratio > 0.0 else 1.0)
        return {**figures, "contact_length_mm": length, "slab_mean_pressure_mpa": slab}

    def get_state(self) -> FEProcessState:
        """A deep copy of everything an episode needs to continue from here."""
        return FEProcessState(self.solver.state.copy(), self.solver.table_args, self._velocity, self._done)

    def set_state(self, state: FEProcessState) -> None:
        """Continue from a state of ``get_state`` (it is copied, so it can be restored again)."""
        self.solver.state = state.solver.copy()
        self.solver.table_args = state.table_args
        self._velocity = state.velocity_mm_s
        self._done = state.done
        self._ready = True
