"""FE results a mechanics user can open: ParaView-readable VTU files, one per control interval, and a ``.pvd``
time series over them (``forgerl simulate --vtk DIR``).

Written by hand (VTK XML, ASCII), so no dependency is needed and a test can read the values back. Each file
holds the deformed mesh (2D models: the (x, z) section at y = 0, as quads in 3D space; 3D: the hexahedra)
with, per cell, the equivalent plastic strain ``plastic_strain``, the von Mises Cauchy stress
``von_mises_mpa`` and the plastic strain rate ``plastic_strain_rate_per_s`` (Gauss-point means), and per
point the displacement ``displacement_mm`` and the die ``contact_pressure_mpa`` (0 off contact). The model is
the symmetric part the solver computes (¼ or ⅛); ParaView's Reflect filter mirrors it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING
from xml.etree import ElementTree

import numpy as np

from forgerl.files import write_atomically

if TYPE_CHECKING:
    from forgerl.fe.solver import Solver

VTK_QUAD, VTK_HEXAHEDRON = 9, 12
"""VTK cell type ids."""


def _data_array(name: str, values: np.ndarray, components: int = 1) -> str:
    flat = " ".join(f"{v:.9g}" for v in np.asarray(values, dtype=np.float64).ravel())
    return (f'<DataArray type="Float64" Name="{name}" NumberOfComponents="{components}" format="ascii">'
            f"{flat}</DataArray>")


def vtu_text(points: np.ndarray, cells: np.ndarray, cell_type: int, point_data: Mapping[str, np.ndarray],
             cell_data: Mapping[str, np.ndarray]) -> str:
    """A VTK XML UnstructuredGrid: points (n, 3) mm, cells (m, k) node ids of one type, named data arrays
    (scalars (n,)/(m,) or vectors (n, 3))."""
    n, m = points.shape[0], cells.shape[0]
    k = cells.shape[1]

    def arrays(data: Mapping[str, np.ndarray]) -> str:
        return "".join(_data_array(name, v, 1 if np.ndim(v) == 1 else np.shape(v)[1]) for name, v in data.items())

    connectivity = " ".join(str(int(i)) for i in cells.ravel())
    offsets = " ".join(str(k * (i + 1)) for i in range(m))
    types = " ".join([str(cell_type)] * m)
    return (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian">\n<UnstructuredGrid>\n'
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{m}">\n'
        f"<Points>{_data_array('Points', points, 3)}</Points>\n"
        "<Cells>"
        f'<DataArray type="Int64" Name="connectivity" format="ascii">{connectivity}</DataArray>'
        f'<DataArray type="Int64" Name="offsets" format="ascii">{offsets}</DataArray>'
        f'<DataArray type="UInt8" Name="types" format="ascii">{types}</DataArray>'
        "</Cells>\n"
        f"<PointData>{arrays(point_data)}</PointData>\n"
        f"<CellData>{arrays(cell_data)}</CellData>\n"
        "</Piece>\n</UnstructuredGrid>\n</VTKFile>\n"
    )


def solver_fields(solver: Solver) -> tuple[np.ndarray, np.ndarray, int, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Points (n, 3), cells, cell type and the point and cell data of the solver's current state."""
    nodes = solver.displaced_nodes()
    u = solver.state.u.reshape(nodes.shape)
    if nodes.shape[1] == 2:  # (x, z) section → (x, 0, z)
        points = np.column_stack([nodes[:, 0], np.zeros(nodes.shape[0]), nodes[:, 1]])
        displacement = np.column_stack([u[:, 0], np.zeros(u.shape[0]), u[:, 1]])
        cell_type = VTK_QUAD
    else:
        points, displacement, cell_type = nodes, u, VTK_HEXAHEDRON
    pressure = np.zeros(nodes.shape[0])
    pressure[solver.mesh.surface_nodes] = solver.contact_pressure()
    point_data = {"displacement_mm": displacement, "contact_pressure_mpa": pressure}
    cell_data = {
        "plastic_strain": solver.element_plastic_strain(),
        "von_mises_mpa": solver.element_stress(),
        "plastic_strain_rate_per_s": solver.element_plastic_rate(),
    }
    return points, solver.mesh.elements, cell_type, point_data, cell_data


class VTKSeries:
    """A ParaView time series in a folder: ``write(solver, time_s)`` adds ``{stem}_{k:04d}.vtu`` and rewrites
    ``{stem}.pvd`` (so the series opens whenever the episode stops).

    :param directory: where the files go (created).
    :param stem: file-name stem (the geometry's name).
    """

    def __init__(self, directory: Path, stem: str) -> None:
        self.directory = Path(directory)
        self.stem = stem
        self.entries: list[tuple[float, str]] = []
        self.directory.mkdir(parents=True, exist_ok=True)

    @property
    def pvd_path(self) -> Path:
        return self.directory / f"{self.stem}.pvd"

    def write(self, solver: Solver, time_s: float) -> Path:
        """Write the solver's state at process time ``time_s`` (s) as the next file of the series."""
        name = f"{self.stem}_{len(self.entries):04d}.vtu"
        text = vtu_text(*solver_fields(solver))
        path = self.directory / name
        write_atomically(path, lambda tmp: tmp.write_text(text))
        self.entries.append((float(time_s), name))
        datasets = "".join(f'<DataSet timestep="{t:.9g}" group="" part="0" file="{f}"/>\n' for t, f in self.entries)
        pvd = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0" byte_order="LittleEndian">\n'
               f"<Collection>\n{datasets}</Collection>\n</VTKFile>\n")
        write_atomically(self.pvd_path, lambda tmp: tmp.write_text(pvd))
        return path

    @property
    def paths(self) -> list[str]:
        """The ``.pvd`` and every VTU written, as strings."""
        return [str(self.pvd_path)] + [str(self.directory / f) for _, f in self.entries]


def read_vtu(path: Path) -> dict[str, np.ndarray]:
    """Every DataArray of a VTU written by ``vtu_text`` by name (``Points``, ``connectivity``, … and the data),
    reshaped to (count, components) where it has several components."""
    root = ElementTree.parse(path).getroot()
    out: dict[str, np.ndarray] = {}
    for array in root.iter("DataArray"):
        values = np.array([float(v) for v in (array.text or "").split()])
        components = int(array.get("NumberOfComponents", "1"))
        out[array.get("Name", "")] = values.reshape(-1, components) if components > 1 else values
    return out
