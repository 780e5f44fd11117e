"""Reads a job's results.uff with pyuff (the Python package) and checks every record
against the job's JSON documents: the ROI centres as nodes (dataset 2411), every
displacement series and every spectrum (58), every mode's shape (55), in mm where a pixel
size is given. Values the format keeps in double precision must agree to 1e-12 (relative),
those it keeps in E13.5 (the abscissa's start and step, the shapes, the frequencies) to
the 6 digits it writes.

    python uff_check.py RESULTS_DIR JOB.json [PIXEL_SIZE_MM]

RESULTS_DIR holds results.uff, displacements.json, spectra.json and report.json (as
`hedpf run --results` writes them)."""

import json
import math
import sys

import numpy as np
import pyuff


def close(got, want, rel, what):
    got = np.asarray(got, dtype=float)
    want = np.asarray(want, dtype=float)
    assert got.shape == want.shape, (what, got.shape, want.shape)
    # The writer flushes magnitudes under 1e-99 to 0, so that its exponents stay two digits.
    bad = np.abs(got - want) > rel * np.abs(want) + 1e-99
    assert not np.any(bad), (what, float(np.max(np.abs(got - want))))


def check(uff_path, displacements, spectra, report, rois, pixel_size_mm=None):
    scale = pixel_size_mm or 1.0
    units = "mm" if pixel_size_mm else "px"
    sets = pyuff.UFF(uff_path).read_sets()
    if isinstance(sets, dict):
        sets = [sets]
    by_type = {}
    for s in sets:
        by_type.setdefault(s["type"], []).append(s)

    (nodes,) = by_type[2411]
    assert list(nodes["node_nums"]) == list(range(1, len(rois) + 1)), nodes["node_nums"]
    close(nodes["x"], [(r["x"] + r["width"] / 2) * scale for r in rois], 1e-15, "node x")
    close(nodes["y"], [(r["y"] + r["height"] / 2) * scale for r in rois], 1e-15, "node y")
    close(nodes["z"], [0.0] * len(rois), 1e-15, "node z")
    node_of = {r["name"]: i + 1 for i, r in enumerate(rois)}

    functions = by_type.get(58, [])
    series = [f for f in functions if f["func_type"] == 1]
    spectra_read = [f for f in functions if f["func_type"] == 12]
    want_series = [(s, d) for s in displacements["series"] for d in ("x", "y")]
    assert len(series) == len(want_series), (len(series), len(want_series))
    fps = displacements["fps"]
    for f, (s, d) in zip(series, want_series):
        what = f"series {s['roi']} band {s['band']} {d}"
        assert f["rsp_node"] == node_of[s["roi"]] and f["rsp_dir"] == (1 if d == "x" else 2), what
        assert f["load_case_id"] == (0 if s["band"] is None else s["band"] + 1), what
        assert f["ordinate_axis_units_lab"] == units and f["abscissa_axis_units_lab"] == "s", what
        close(f["data"], np.asarray(s["dx" if d == "x" else "dy"]) * scale, 1e-12, what)
        times = np.arange(len(s["dx"])) / fps
        close(f["x"], times, 1e-5, what + " time")
    assert len(spectra_read) == len(spectra), (len(spectra_read), len(spectra))
    for f, s in zip(spectra_read, spectra):
        what = f"spectrum {s['roi']} band {s['band']} {s['direction']}"
        assert f["rsp_node"] == node_of[s["roi"]] and f["rsp_dir"] == (1 if s["direction"] == "x" else 2), what
        assert f["abscissa_axis_units_lab"] == "Hz", what
        close(f["data"], np.asarray(s["amplitude"]) * scale, 1e-12, what)
        close(f["x"], s["frequencies_hz"], 1e-5, what + " frequency")

    shapes = by_type.get(55, [])
    assert len(shapes) == len(report["modes"]), (len(shapes), len(report["modes"]))
    for m, (shape, mode) in enumerate(zip(shapes, report["modes"])):
        what = f"mode {m + 1} at {mode['frequency_hz']} Hz"
        assert shape["mode_n"] == m + 1, what
        close([shape["freq"]], [mode["frequency_hz"]], 1e-5, what)
        kept = [i for i, v in enumerate(mode["ods"]) if v is not None]
        assert list(shape["node_nums"]) == [i + 1 for i in kept], what
        x = [mode["ods"][i] if report["directions"][i] == "x" else 0.0 for i in kept]
        y = [mode["ods"][i] if report["directions"][i] == "y" else 0.0 for i in kept]
        # The ODS's largest |value| is 1; E13.5 keeps it to 5e-6.
        assert np.max(np.abs(shape["r1"] - x)) <= 5e-6 and np.max(np.abs(shape["r2"] - y)) <= 5e-6, what
        assert np.all(shape["r3"] == 0.0), what
    return len(sets), len(series), len(spectra_read), len(shapes)


def main(results_dir, job_path, pixel_size_mm=None):
    read = lambda name: json.load(open(f"{results_dir}/{name}"))
    rois = json.load(open(job_path))["rois"]
    counts = check(
        f"{results_dir}/results.uff",
        read("displacements.json"),
        read("spectra.json"),
        read("report.json"),
        rois,
        float(pixel_size_mm) if pixel_size_mm else None,
    )
    print(
        f"pyuff read {counts[0]} records of {results_dir}/results.uff: 1 node set ({len(rois)} nodes), "
        f"{counts[1]} series, {counts[2]} spectra, {counts[3]} shapes, each equal to the JSON"
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
