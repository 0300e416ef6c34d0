"""What the commands print: tables and lines made by the library from its reports."""
import pytest

from facespace.errors import FacespaceError
from facespace.reports.summaries import (batch_table, correspondence_lines, fit_evaluation_line,
                                         landmark_prediction_line, model_quality_table,
                                         population_table, raise_for_failures,
                                         sequence_batch_lines, sequence_batch_table,
                                         sequence_evaluation_line)

RECORDS = [
    {"key": "b", "ok": False, "seconds": 0.5, "error": "scan.ply: empty mesh"},
    {"key": "a", "ok": True, "seconds": 1.234, "result": {"vertex_error": 0.51234, "n": 3}},
    {"key": "c", "ok": True, "skipped": True, "seconds": 0.0, "result": {}},
]


def test_batch_table_sorts_items_and_says_what_happened():
    t = batch_table(RECORDS, "fit-batch")
    assert t.title == "fit-batch: 3 items"
    assert t.columns == ("item", "status", "seconds", "notes")
    assert t.rows == [("a", "ok", "1.23", "vertex_error 0.512"),
                      ("b", "FAILED", "0.50", "scan.ply: empty mesh"),
                      ("c", "skipped", "0.00", "")]


def test_sequence_batch_summary():
    summary = {"variants": {"combined": {"sequences": 3, "ok": 2, "registered": 1}},
               "records": [
                   {"key": "s1/combined", "ok": True, "seconds": 12.34,
                    "result": {"distance_median_mm": 0.456, "vertex_error_median_mm": 1.234}},
                   {"key": "s2/combined", "ok": True, "seconds": 3.0,
                    "result": {"distance_median_mm": 0.4, "vertex_error_median_mm": None}},
                   {"key": "s3/combined", "ok": False, "seconds": 0.1, "error": "no frames"}]}
    t = sequence_batch_table(summary)
    assert t.title == "register-batch: 3 registrations"
    assert t.rows == [("s1/combined", "ok", "12.3", "0.46", "1.23"),
                      ("s2/combined", "ok", "3.0", "0.40", ""),
                      ("s3/combined", "FAILED", "0.1", "", "no frames")]
    (line,) = sequence_batch_lines(summary)
    assert line.startswith("combined: 2/3 ran, 1 registered successfully (median vertex "
                           "error ≤ 1.5 × the model oracle's")


def test_failures_become_one_user_error_naming_the_manifest():
    raise_for_failures(0, 5, "m.csv", "out/summary.json")
    with pytest.raises(FacespaceError, match="2 of 5 items failed .*out/summary.json") as e:
        raise_for_failures(2, 5, "m.csv", "out/summary.json")
    assert "m.csv" in str(e.value)


def test_evaluation_landmark_and_correspondence_lines():
    s = {"sequences": 4, "vertex_error_mm": {"median": 1.234, "fraction_below_1mm": 0.4},
         "oracle_vertex_error_mm": {"median": 0.9},
         "registered_fraction": 0.75, "registered_fraction_absolute": 0.5,
         "consecutive_frame_movement_mm": {"fraction_below_1mm": 0.987}}
    line = sequence_evaluation_line(s, 1.5)
    assert line == ("4 sequences: vertex error median 1.23 mm (40 % < 1 mm), oracle median "
                    "0.90 mm, registered 75 % (≤ 1.5 mm: 50 %), consecutive-frame movement "
                    "< 1 mm 98.7 %")
    s["landmark_error_mm"] = {"median": 2.5, "success_rate": 0.9}
    assert sequence_evaluation_line(s, 1.5).endswith("landmarks median 2.50 mm, success 90 %")

    rep = {"n_frames": 10, "seconds": {"total": 5.0, "reading": 1.0}}
    assert landmark_prediction_line(rep, 5) == ("10 frames: landmarks in 5.00 s (0.500 s/frame, "
                                                "reading 1.00 s)")
    rep.update(landmark_error_mm={"median": 1.61}, success_rate=0.764)
    assert landmark_prediction_line(rep, 5).endswith(
        "; error median 1.61 mm, 76 % of frames with all landmarks within 5 mm")

    its = [{"energy": 74.6301}, {"energy": 51.3}, {"energy": 46.79812}]
    assert correspondence_lines(its) == ["2 iterations, E 74.6301 → 46.7981"]
    c = {"correspondence_error_mm": {"before": {"median": 2.5174}, "after": {"median": 1.0741}}}
    assert correspondence_lines(its, c)[1] == ("true correspondence error median 2.517 → "
                                               "1.074 mm")


def test_model_quality_and_population_tables():
    q = {"compactness": [0.5, 0.8, 0.9], "generalization_mm": {"mean": 1.23456, "std": 0.1},
         "specificity_mm": {"mean": 2.0, "std": 0.25}}
    t = model_quality_table({"model": {"identity_components": 2, "expression_components": 3},
                             "identity": q, "expression": q})
    assert t.columns[0] == "mode" and len(t.rows) == 2
    assert t.rows[0] == ("identity", "2", "80.0 %", "1.235 ± 0.100", "2.000 ± 0.250")
    assert t.rows[1][2] == "90.0 %"
    (row,) = model_quality_table({"model": {"components": 1}, "pca": q}).rows
    assert row == ("1", "50.0 %", "1.235 ± 0.100", "2.000 ± 0.250")
    stats = {"identity": {"at_30": 0.861}, "expression": {"at_7": None},
             "intensity_linearity": {"mean": 0.25}, "interaction_fraction": 0.12,
             "drift_mm": None, "additive_vs_multilinear": None}
    t = population_table(stats)
    assert t.rows[0] == ("identity compactness at 30", "86.1 %", "86.0 %")
    assert t.rows[1] == ("expression compactness at 7", "–", "85.0 %")
    assert ("drift median / p90", "–", "") in t.rows and len(t.rows) == 5


def test_fit_evaluation_line_names_the_oracles_it_has():
    rep = {"vertex_error_mm": {"median": 1.5334, "fraction_below_1mm": 0.221},
           "surface_error_mm": {"median": 0.616}}
    assert fit_evaluation_line(rep) == ("vertex error median 1.533 mm, 22.1 % below 1 mm; "
                                        "surface error median 0.616 mm")
    rep.update(oracle_vertex_error_mm={"median": 1.052}, oracle_surface_error_mm={"median": 0.595})
    assert fit_evaluation_line(rep).endswith("; oracle median 1.052 mm, surface oracle median "
                                             "0.595 mm")
    rep["oracle_box_vertex_error_mm"] = {"median": 1.1}
    assert "oracle median 1.052 mm (in the box 1.100 mm)" in fit_evaluation_line(rep)
