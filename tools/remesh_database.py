"""Write a database in a second topology (midpoint subdivision, or libigl decimation) as
``Id_<i>_Exp<j>.ply`` meshes with the author's ``FileCollection.txt`` and the template's
landmarks as ``LmksAll_Indices.txt`` (``name index``), which ``db import --template first``
picks up (:func:`facespace.data.remesh.remesh_database` carries every shape over exactly).

The acceptance of issue #13::

    facespace synth population --identities 12 --intensities 1 --seed 1 --out acc/db.npz
    python tools/remesh_database.py acc/db.npz acc/remeshed [--method decimate]
    facespace db import acc/remeshed/FileCollection.txt --template first --out acc/remeshed.npz
"""
from __future__ import annotations

import argparse
from pathlib import Path

from facespace.data import FaceDatabase
from facespace.data.remesh import METHODS, remesh_database
from facespace.io import write_mesh, write_text


def remesh(database: str | Path, out: str | Path, method: str = "subdivide",
           faces: int | None = None) -> Path:
    """Write the remeshed database into ``out``; returns the FileCollection.txt path."""
    db = remesh_database(FaceDatabase.load(database), method, faces)
    out = Path(out)
    tpl = db.template
    names = []
    for j in range(db.n_expressions):
        for i in range(db.n_identities):
            name = f"Id_{i + 1}_Exp{j + 1}.ply"
            names.append(name)
            if db.present[i, j]:
                write_mesh(out / name, db.shapes[i, j], tpl.triangles)
    write_text(out / "LmksAll_Indices.txt",
               "".join(f"{k} {v}\n" for k, v in tpl.landmarks.items()))
    return write_text(out / "FileCollection.txt",
                      f"{db.n_expressions} #Expressions\n{db.n_identities} #Identities\n"
                      + "\n".join(names) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("database")
    p.add_argument("out")
    p.add_argument("--method", choices=METHODS, default="subdivide")
    p.add_argument("--faces", type=int, help="decimate: triangles to keep (default 60 %%)")
    a = p.parse_args()
    print(f"wrote {remesh(a.database, a.out, a.method, a.faces)}")


if __name__ == "__main__":
    main()
