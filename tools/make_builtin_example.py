#!/usr/bin/env python3
"""Derives the built-in example (data/gait10dof18musc_walk/) from an
OpenSim-exported gait10dof18musc walking bundle.

It keeps every second frame of the gait cycle (51 of 101) and only the arrays
the engine reads (max isometric forces go into meta.json), and writes a reduced meta.json that states the origin.

    python3 tools/make_builtin_example.py ../shared/fixtures/gait10dof18musc_walk/bundle data/gait10dof18musc_walk
"""
import json
import sys
from pathlib import Path

import numpy as np

STRIDE = 2
ARRAYS = ["times", "B", "tau", "reaction_f0", "reaction_G", "so_activation"]


def main(src: Path, dst: Path) -> None:
    meta = json.loads((src / "meta.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    for name in ARRAYS:
        a = np.load(src / f"{name}.npy")[::STRIDE]
        np.save(dst / f"{name}.npy", np.ascontiguousarray(a, dtype="<f8"))
    times = np.load(dst / "times.npy")
    keep = [
        "coord_names", "coord_motion_type", "coord_is_root", "muscle_dofs",
        "muscle_dof_names", "muscle_names", "muscle_class", "joints", "gravity",
    ]
    out = {k: meta[k] for k in keep}
    out.update(
        name="gait10dof18musc_walk",
        format="musclespace bundle v1 (same layout as the OpenSim export bundles)",
        derived_from=(
            "OpenSim 4.6 export of the gait10dof18musc subject01 walking trial "
            "(opensim-models, Tutorials/Working_with_Static_Optimization, commit "
            "20a888b9655e73fb84963d6e03eee3752cf6074b); every second frame kept"
        ),
        body_mass_kg=meta["body_mass_kg"],
        max_isometric_force_n=[float(v) for v in np.load(src / "Fmax.npy")],
        n_frames=int(times.shape[0]),
        n_coords=meta["n_coords"],
        n_muscles=meta["n_muscles"],
        n_joints=meta["n_joints"],
        static_optimization={
            "reserves": meta["static_optimization"]["reserves"],
            "use_muscle_physiology": False,
            "note": "so_activation.npy: OpenSim StaticOptimization activations at these frames",
        },
    )
    (dst / "meta.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
