"""Particle snapshots as legacy VTK polydata (ParaView opens them, as LIGGGHTS users
expect from ``dump custom/vtk``), readable back for restarts.

A snapshot holds, per particle still in the simulation: position, radius, velocity, spin
(angular velocity), world and the particle's index within its world.  It does not hold
tangential contact histories: a restart from it starts with fresh contacts (exact restarts
need the whole :class:`~demwarp.simulation.State`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FIELDS = (("radius", 1, float), ("velocity", 3, float), ("spin", 3, float),
          ("world", 1, int), ("index", 1, int))


def snapshot(sim) -> dict:
    """The active particles of a :class:`~demwarp.simulation.Simulation` as arrays."""
    keep = sim.active()
    model = sim.model
    local = np.arange(model.n_particles) - model.world_start[model.world]
    return {"position": sim.positions()[keep], "radius": model.radius[keep],
            "velocity": sim.velocities()[keep], "spin": sim.spins()[keep],
            "world": model.world[keep].astype(int), "index": local[keep].astype(int),
            "time": sim.time, "step": sim.steps}


def write_vtk(path, snap: dict) -> Path:
    """Write a snapshot dict (see :func:`snapshot`) as an ASCII legacy VTK file."""
    path = Path(path)
    x = np.asarray(snap["position"], float)
    n = len(x)
    with path.open("w") as fh:
        fh.write("# vtk DataFile Version 3.0\n")
        fh.write(f"demwarp step {int(snap.get('step', 0))} time {float(snap.get('time', 0.0))!r}\n")
        fh.write("ASCII\nDATASET POLYDATA\n")
        fh.write(f"POINTS {n} double\n")
        np.savetxt(fh, x, fmt="%.17g")
        fh.write(f"VERTICES {n} {2 * n}\n")
        np.savetxt(fh, np.column_stack([np.ones(n, int), np.arange(n)]), fmt="%d")
        fh.write(f"POINT_DATA {n}\n")
        for name, width, kind in FIELDS:
            a = np.asarray(snap[name]).reshape(n, width)
            vtype = "double" if kind is float else "int"
            fmt = "%.17g" if kind is float else "%d"
            if width == 1:
                fh.write(f"SCALARS {name} {vtype} 1\nLOOKUP_TABLE default\n")
            else:
                fh.write(f"VECTORS {name} {vtype}\n")
            np.savetxt(fh, a, fmt=fmt)
    return path


def read_vtk(path) -> dict:
    """Read a file written by :func:`write_vtk` back into a snapshot dict."""
    path = Path(path)
    lines = path.read_text().split("\n")
    if not lines[0].startswith("# vtk DataFile") or len(lines) < 5:
        raise ValueError(f"{path}: not a legacy VTK file")
    head = lines[1].split()
    out = {"step": int(head[2]), "time": float(head[4])} if len(head) >= 5 and head[0] == "demwarp" \
        else {"step": 0, "time": 0.0}
    i = 0

    def block(start: int, count: int, width: int, kind) -> np.ndarray:
        data = np.array(" ".join(lines[start:start + count]).split(), dtype=kind)
        if data.size != count * width:
            raise ValueError(f"{path}: expected {count * width} values after line {start}")
        return data.reshape(count, width) if width > 1 else data

    widths = {name: (w, k) for name, w, k in FIELDS}
    while i < len(lines):
        words = lines[i].split()
        if not words:
            i += 1
            continue
        if words[0] == "POINTS":
            n = int(words[1])
            out["position"] = block(i + 1, n, 3, float)
            i += 1 + n
        elif words[0] in ("SCALARS", "VECTORS") and words[1] in widths:
            width, kind = widths[words[1]]
            skip = 2 if words[0] == "SCALARS" else 1
            out[words[1]] = block(i + skip, n, width, kind)
            i += skip + n
        else:
            i += 1
    missing = [name for name, _, _ in FIELDS if name not in out] + \
        ([] if "position" in out else ["position"])
    if missing:
        raise ValueError(f"{path}: missing fields {missing}")
    return out
