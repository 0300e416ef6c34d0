"""4D commands: ``synth sequence``, ``register-sequence``, ``register-batch``,
``evaluate-sequences``."""
from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

from ..errors import FacespaceError
from ._common import console, out, progress_bar, simple, write_json


def add_synth_parser(synth_sub) -> None:
    p = synth_sub.add_parser(
        "sequence", help="a simulated 4D sequence (neutral → apex → neutral) with ground truth",
        description="Scan a database subject frame by frame while performing an expression "
        "(random speed profile and apex time, small head motion), like BU-4DFE: each frame an "
        "independent scan. Writes DIR/frame_NNNN.ply, DIR/ground_truth/ (template topology and "
        "true landmarks per frame), DIR/simulated_landmarks/ and DIR/sequence.json.")
    p.add_argument("--database", required=True, help="a database from `synth population`")
    p.add_argument("--identity", required=True, help="identity id or row number")
    p.add_argument("--expression", required=True, help="expression name, e.g. surprise")
    p.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--preset", default="di3d", choices=["3dmd", "di3d", "kinect"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true", help="fast motion (apex within a few frames)")
    p.add_argument("--tongue", action="store_true", help="mouth wide open, tongue visible")
    p.add_argument("--noisy-frames", type=float, default=0.0,
                   help="fraction of frames with 4× scanner noise (default 0)")
    p.add_argument("--no-return", action="store_true",
                   help="the sequence ends at the apex (does not return to neutral)")
    p.add_argument("--head-rotation", type=float, default=3.0,
                   help="amplitude of the head motion, degrees (default 3)")
    p.add_argument("--head-translation", type=float, default=4.0,
                   help="amplitude of the head motion, mm (default 4)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_synth_sequence)


def add_parser(sub) -> None:
    r = sub.add_parser(
        "register-sequence", help="register a 4D sequence with a multilinear model",
        description="Spatial registration of a whole sequence (thesis §4.3): one identity and "
        "an expression curve minimising E_D + w_L E_L + w_T E_T with box priors; per-frame "
        "initial fits, multi-resolution. Writes one mesh per frame (template topology, scan "
        "frame), registration.npz and registration.json into --out.")
    r.add_argument("model", help="model file or 'default'")
    r.add_argument("sequence", help="sequence folder")
    _registration_options(r)
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--json", help="also write the report here (holds `seconds`)")
    r.set_defaults(func=run_register_sequence)

    b = sub.add_parser(
        "register-batch", help="register many sequences (dask, resumable)",
        description="Register every sequence of a manifest CSV (columns sequence and "
        "optionally landmarks, id; paths relative to the manifest) on dask.distributed. "
        "Finished registrations are skipped; a summary (success counts per variant, error "
        "table) closes the run.")
    b.add_argument("model", help="model file or 'default'")
    b.add_argument("manifest")
    b.add_argument("--out", required=True, help="output folder (one sub-folder per item)")
    b.add_argument("--variants", nargs="+", default=["combined"],
                   help="variants of Table 4.3 to run for every sequence (default combined)")
    b.add_argument("--temporal-weight", type=float, default=1e4)
    b.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    b.add_argument("--scheduler", help="address of an existing dask scheduler")
    b.set_defaults(func=run_register_batch)

    e = sub.add_parser(
        "evaluate-sequences", help="errors of registered sequences against ground truth",
        description="Vertex errors, temporal coherence (consecutive-frame movement, Fig. 4.11), "
        "landmark errors and success counts of registered sequences against their ground-truth "
        "sequence folders (one per registration, same order); optional expression recognition. "
        "Writes the JSON and PNG plots next to it.")
    e.add_argument("registrations", nargs="+", metavar="REGDIR")
    e.add_argument("--ground-truth", nargs="+", required=True, metavar="GTDIR")
    e.add_argument("--landmarks", nargs="+", metavar="LMKDIR",
                   help="predicted landmark folders (default: those the registrations used)")
    e.add_argument("--success-mm", type=float, default=1.5,
                   help="median vertex error of a successful registration (default 1.5 mm)")
    e.add_argument("--model", help="with --train-database: expression recognition")
    e.add_argument("--train-database", help="static database to train the recogniser on")
    e.add_argument("--json", required=True)
    e.set_defaults(func=run_evaluate_sequences)


def _registration_options(r) -> None:
    r.add_argument("--landmarks", help="folder of <frame>.lmk.txt (predicted or given)")
    r.add_argument("--variant", default="combined",
                   choices=["base", "base-multires", "base-lmks", "combined"],
                   help="Table 4.3 variant (default combined: landmarks + multi-resolution)")
    r.add_argument("--temporal-weight", type=float, default=None,
                   help="w_T (default 10 000, thesis eq. 4.5; wavelet models: 1, eq. 5.8)")
    r.add_argument("--landmark-weight", type=float, default=0.0,
                   help="w_L during the sequence optimisation (default 0)")
    r.add_argument("--init-landmark-weight", type=float, default=0.2,
                   help="w_L of the per-frame initial fits (default 0.2)")
    r.add_argument("--no-neutral-endpoints", action="store_true",
                   help="the sequence need not start and end neutral")
    r.add_argument("--fixed-poses", action="store_true",
                   help="keep each frame's pose from the initialisation (thesis); default: "
                   "a rigid update per frame and step")
    r.add_argument("--coarse-iterations", type=int, default=6)
    r.add_argument("--fine-iterations", type=int, default=3)


def _options(a):
    from ..fitting.sequence import SequenceOptions

    return SequenceOptions(variant=a.variant,
                           temporal_weight=1e4 if a.temporal_weight is None else a.temporal_weight,
                           landmark_weight=a.landmark_weight,
                           init_landmark_weight=a.init_landmark_weight,
                           neutral_endpoints=not a.no_neutral_endpoints,
                           coarse_iterations=a.coarse_iterations,
                           fine_iterations=a.fine_iterations, refine_poses=not a.fixed_poses)


def run_synth_sequence(a: argparse.Namespace) -> int:
    from ..data.database import FaceDatabase
    from ..synth.sequence import SequenceOptions, synthesize_sequence

    db = FaceDatabase.load(a.database)
    ident = int(a.identity) if a.identity.isdigit() else a.identity
    opt = SequenceOptions(frames=a.frames, preset=a.preset, seed=a.seed, fast=a.fast,
                          tongue=a.tongue, noisy_frames=a.noisy_frames,
                          return_to_neutral=not a.no_return, head_rotation_deg=a.head_rotation,
                          head_translation_mm=a.head_translation)
    with progress_bar() as update:
        seq = synthesize_sequence(db, ident, a.expression, opt,
                                  progress=simple(update, "scanning frames"))
    seq.write(a.out)
    console.print(f"wrote {a.out}: {a.frames} frames of {seq.identity_id} / {a.expression} "
                  f"({a.preset}), apex at frame {seq.apex_frame}")
    return 0


def register_sequence_folder(model_path: str, seq_dir: str, out_dir: str,
                             landmarks_dir: str | None, options, json_path: str | None = None,
                             progress=None, wavelet_temporal_weight: float | None = None) -> dict:
    """Register one sequence folder and write its registration folder (JSON last). A
    multilinear wavelet model file is tracked frame by frame (thesis §5.2.2, dynamic)."""
    from ..fitting.sequence import register_sequence
    from ..io import write_mesh
    from ..io.sequences import load_sequence_frames, write_registration_arrays
    from ..models import load_model

    from ..models import MultilinearWaveletModel

    model = load_model(model_path)
    meta, frames = load_sequence_frames(seq_dir, landmarks_dir, None)
    if not any(f.landmarks for f in frames):
        raise FacespaceError("no landmarks for any frame: pass --landmarks DIR (from "
                             "`facespace landmarks`)", seq_dir)
    if isinstance(model, MultilinearWaveletModel):
        from ..fitting.wavelet import WaveletFitOptions, register_sequence_wavelet
        wt = wavelet_temporal_weight if wavelet_temporal_weight is not None else 1.0
        reg = register_sequence_wavelet(model, frames, WaveletFitOptions(temporal_weight=wt),
                                        progress=progress)
        identity, expression = np.zeros(0), np.zeros((len(frames), 0))
    else:
        reg = register_sequence(model, frames, options, progress)
        identity, expression = reg.identity, reg.expression
    outp = Path(out_dir)
    names = [f.name for f in frames]
    for name, v in zip(names, reg.vertices):
        write_mesh(outp / f"{name}.ply", v, model.template.triangles)
    write_registration_arrays(outp, identity, expression, reg.scan_to_model, names,
                              str(meta.get("expression", "")), str(meta.get("identity_id", "")),
                              reg.variant)
    rep = {"sequence": str(seq_dir), "landmarks_dir": str(landmarks_dir or ""),
           "model": str(model_path), "frame_names": names, **reg.report()}
    if json_path:
        write_json(json_path, rep)
    write_json(outp / "registration.json", rep)
    med = float(np.median([d["median"] for d in reg.distance_mm]))
    return {"seconds": reg.seconds, "distance_median_mm": med}


def run_register_sequence(a: argparse.Namespace) -> int:
    from ..models import default_model_path

    model = str(default_model_path()) if a.model == "default" else a.model
    with progress_bar() as update:
        r = register_sequence_folder(model, a.sequence, a.out, a.landmarks, _options(a), a.json,
                                     update, a.temporal_weight)
    console.print(f"wrote {a.out}: registered in {r['seconds']:.1f} s, scan distance median "
                  f"{r['distance_median_mm']:.2f} mm")
    return 0


def _read_sequence_manifest(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        raise FacespaceError("no such file", path)
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    if not rows or "sequence" not in rows[0]:
        raise FacespaceError("manifest needs a 'sequence' column (and optionally landmarks, "
                             "id)", path)
    for r in rows:
        r["sequence"] = str(path.parent / r["sequence"])
        r["id"] = r.get("id") or Path(r["sequence"]).name
        if r.get("landmarks"):
            r["landmarks"] = str(path.parent / r["landmarks"])
    if len({r["id"] for r in rows}) != len(rows):
        raise FacespaceError("manifest has repeated ids", path)
    return rows


def _ground_truth_errors(out_dir, seq_dir) -> dict:
    """Median vertex error and success of a registration where its sequence has ground truth."""
    from ..fitting.sequence_evaluation import evaluate_registration

    if not (Path(seq_dir) / "sequence.json").exists():
        return {}
    try:
        ev = evaluate_registration(out_dir, seq_dir)
    except FacespaceError:
        return {}
    return {"vertex_error_median_mm": ev["vertex_error_mm"]["median"],
            "registered": float(ev["registered"])}


def _register_item(model_path, seq_dir, out_dir, landmarks_dir, variant, temporal_weight):
    from ..fitting.sequence import SequenceOptions

    opts = SequenceOptions(variant=variant, temporal_weight=temporal_weight)
    landmarks_dir = landmarks_dir or str(Path(seq_dir) / "simulated_landmarks")
    r = register_sequence_folder(model_path, seq_dir, out_dir, landmarks_dir, opts)
    return {**r, **_ground_truth_errors(out_dir, seq_dir)}


def run_register_batch(a: argparse.Namespace) -> int:
    from rich.table import Table

    from ..batch import BatchItem, run_batch
    from ..fitting.sequence import VARIANTS
    from ..models import default_model_path

    bad = [v for v in a.variants if v not in VARIANTS]
    if bad:
        raise FacespaceError(f"unknown variant {bad[0]!r} (known: {', '.join(VARIANTS)})")
    rows = _read_sequence_manifest(a.manifest)
    model = str(default_model_path()) if a.model == "default" else a.model
    outdir = Path(a.out)
    outdir.mkdir(parents=True, exist_ok=True)
    items = []
    for r in rows:
        for v in a.variants:
            d = outdir / r["id"] / v if len(a.variants) > 1 else outdir / r["id"]
            items.append(BatchItem(f"{r['id']}/{v}", str(d / "registration.json"),
                                   dict(model_path=model, seq_dir=r["sequence"], out_dir=str(d),
                                        landmarks_dir=r.get("landmarks") or None, variant=v,
                                        temporal_weight=a.temporal_weight)))
    with progress_bar() as update:
        recs = run_batch(_register_item, items, a.workers, a.scheduler,
                         simple(update, "registering sequences"))
    recs = sorted(recs, key=lambda r: r["key"])
    by_key = {it.key: it for it in items}
    t = Table(title=f"register-batch: {len(recs)} registrations")
    for c in ("item", "status", "seconds", "scan dist. mm", "vertex err. mm"):
        t.add_column(c)
    per_variant: dict[str, dict] = {}
    for r in recs:
        v = r["key"].rsplit("/", 1)[1]
        res = r.get("result") or {}
        if r.get("skipped"):
            kw = by_key[r["key"]].kwargs
            res = _ground_truth_errors(kw["out_dir"], kw["seq_dir"])
        pv = per_variant.setdefault(v, {"sequences": 0, "ok": 0, "registered": 0})
        pv["sequences"] += 1
        pv["ok"] += int(r["ok"])
        pv["registered"] += int(res.get("registered", 0) or 0)
        status = "skipped" if r.get("skipped") else "ok" if r["ok"] else "FAILED"
        t.add_row(r["key"], status, f"{r['seconds']:.1f}",
                  f"{res['distance_median_mm']:.2f}" if "distance_median_mm" in res else "",
                  f"{res['vertex_error_median_mm']:.2f}" if "vertex_error_median_mm" in res
                  else r.get("error", ""))
    out.print(t)
    for v, pv in per_variant.items():
        out.print(f"{v}: {pv['ok']}/{pv['sequences']} ran, {pv['registered']} registered "
                  f"successfully (median vertex error ≤ 1.5 mm, where ground truth is known)")
    write_json(outdir / "summary.json", {"items": len(recs), "variants": per_variant,
                                         "records": recs})
    return 0 if all(r["ok"] for r in recs) else 1


def run_evaluate_sequences(a: argparse.Namespace) -> int:
    from ..fitting.sequence_evaluation import evaluate_registration, summarise

    if len(a.ground_truth) != len(a.registrations):
        raise FacespaceError(f"{len(a.registrations)} registrations but {len(a.ground_truth)} "
                             "ground-truth folders (give one per registration, same order)")
    if a.landmarks and len(a.landmarks) != len(a.registrations):
        raise FacespaceError("give one --landmarks folder per registration")
    results = []
    for k, (reg, gt) in enumerate(zip(a.registrations, a.ground_truth)):
        results.append(evaluate_registration(reg, gt, a.landmarks[k] if a.landmarks else None,
                                             a.success_mm))
    summary = summarise(results)
    report = {"summary": summary,
              "sequences": [{k: v for k, v in r.items() if k != "_arrays"} for r in results]}
    if a.model and a.train_database:
        report["recognition"] = _recognition(a.model, a.train_database, a.registrations)
    elif a.model or a.train_database:
        raise FacespaceError("expression recognition needs both --model and --train-database")
    write_json(a.json, report)
    _plots(results, Path(a.json))
    s = summary
    msg = (f"{s['sequences']} sequences: vertex error median {s['vertex_error_mm']['median']:.2f}"
           f" mm ({100 * s['vertex_error_mm']['fraction_below_1mm']:.0f} % < 1 mm), registered "
           f"{100 * s['registered_fraction']:.0f} %, consecutive-frame movement < 1 mm "
           f"{100 * s['consecutive_frame_movement_mm']['fraction_below_1mm']:.1f} %")
    if "landmark_error_mm" in s:
        msg += (f", landmarks median {s['landmark_error_mm']['median']:.2f} mm, success "
                f"{100 * s['landmark_error_mm']['success_rate']:.0f} %")
    out.print(msg)
    console.print(f"wrote {a.json}")
    return 0


def _recognition(model_path, db_path, reg_dirs) -> dict:
    from ..data.database import FaceDatabase
    from ..models import load_model
    from ..motion.recognition import recognize_registrations

    model = load_model(model_path)
    db = FaceDatabase.load(db_path)
    out = {}
    for classes in (("anger", "happiness", "surprise"), ("happiness", "sadness", "surprise")):
        out["/".join(classes)] = recognize_registrations(model, db, reg_dirs, classes)
    return out


def _plots(results: list[dict], json_path: Path) -> None:
    from ..data.kit import default_template
    from ..viz.plots import plot_cumulative_errors
    from ..viz.render import render_mesh

    stem = json_path.with_suffix("")
    err = np.concatenate([r["_arrays"]["vertex_error"] for r in results])      # (ΣF, n)
    move = np.concatenate([r["_arrays"]["movement"].ravel() for r in results])
    plot_cumulative_errors({"vertex error to ground truth": err.ravel()},
                           f"{stem}_vertex_errors.png")
    curves = {"registration": move}
    gtm = [r["_arrays"]["ground_truth_movement"] for r in results]
    if all(g is not None for g in gtm):
        curves["ground truth"] = np.concatenate([g.ravel() for g in gtm])
    plot_cumulative_errors(curves, f"{stem}_movement.png", max_mm=2.0,
                           xlabel="consecutive-frame movement [mm]")
    tpl = default_template()
    med = np.median(err, axis=0)
    render_mesh(f"{stem}_median_error.png", tpl.vertices, tpl.triangles, values=med,
                title=f"per-vertex median error, {len(results)} sequences",
                colorbar_label="vertex error [mm]", vmin=0.0, vmax=max(2.0, float(med.max())))
