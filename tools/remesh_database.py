"""Write a database in a second topology: every shape midpoint-subdivided (4 triangles per
triangle, a different vertex count; the transfer is exact because subdivision is linear), as
``Id_<i>_Exp<j>.ply`` meshes with the author's ``FileCollection.txt`` and the landmarks of the
template as ``landmarks.txt`` (``name index``: subdivision keeps the original vertices first).

The acceptance of issue #13::

    facespace synth population --identities 12 --intensities 1 --seed 1 --out acc/db.npz
    python tools/remesh_database.py acc/db.npz acc/remeshed
    facespace db import acc/remeshed/FileCollection.txt --template first --out acc/remeshed.npz
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

from facespace.data import FaceDatabase
from facespace.io import write_mesh, write_text


def remesh(database: str | Path, out: str | Path) -> Path:
    """Write the subdivided database into ``out``; returns the FileCollection.txt path."""
    db = FaceDatabase.load(database)
    out = Path(out)
    tpl = db.template
    names = []
    for j in range(db.n_expressions):
        for i in range(db.n_identities):
            name = f"Id_{i + 1}_Exp{j + 1}.ply"
            names.append(name)
            if db.present[i, j]:
                v, f = trimesh.remesh.subdivide(np.asarray(db.shapes[i, j], float), tpl.triangles)
                write_mesh(out / name, v, f)
    write_text(out / "landmarks.txt", "".join(f"{k} {v}\n" for k, v in tpl.landmarks.items()))
    return write_text(out / "FileCollection.txt",
                      f"{db.n_expressions} #Expressions\n{db.n_identities} #Identities\n"
                      + "\n".join(names) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("database")
    p.add_argument("out")
    a = p.parse_args()
    print(f"wrote {remesh(a.database, a.out)}")


if __name__ == "__main__":
    main()
