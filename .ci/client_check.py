"""Drives the real server with the client generated, unedited, from openapi/openapi.json,
through every operation the document lists (the check at the end fails on one left out):
create a recording, upload two frames, seal it, read it back; then a recording of a still
edge, a job on it (with an Idempotency-Key), its progress, its displacements and its modal
results (spectra, frequencies, report, the series table); a magnified job's results.uff,
read back by pyuff; the multipart and tar uploads, the frame list and a frame, the lists,
the event stream, a cancel, a delete, the probes and the edge models."""

import io
import json
import os
import struct
import sys
import tarfile
import tempfile
import time
import zlib

import uff_check

from hedpf_client import Client
from hedpf_client.api.edge_models import list_ as list_edge_models
from hedpf_client.api.jobs import cancel, create as create_job, events, get as get_job, list_ as list_jobs
from hedpf_client.api.results import create as compare, displacements, export, frequencies, magnified, report, spectra
from hedpf_client.api.recordings import (
    create,
    delete,
    get,
    get_frame,
    list_ as list_recordings,
    list_frames,
    post_archive,
    post_frames,
    put_frame,
    seal,
    suggest,
)
from hedpf_client.api.service import healthz, readyz
from hedpf_client.models import (
    BandSpec,
    Comparison,
    ComparisonRequest,
    CreateRecording,
    Displacements,
    EdgeModelList,
    Frame,
    FramePage,
    FramesAdded,
    Frequencies,
    Health,
    Job,
    JobPage,
    JobSpec,
    MultipartFrames,
    Problem,
    Readiness,
    Recording,
    RecordingPage,
    Report,
    RoiSpec,
    RoiSuggestions,
    SeriesSpectrum,
)
from hedpf_client.types import File


def png_of(width: int, height: int, pixel) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\x00" + bytes(pixel(x, y) for x in range(width)) for y in range(height))
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(rows))
        + chunk(b"IEND", b"")
    )


def gray_png(width: int, height: int, shade: int) -> bytes:
    return png_of(width, height, lambda x, y: (shade + x + y) % 256)


def wait_succeeded(client: Client, job: Job) -> Job:
    deadline = time.monotonic() + 60
    while job.state.value not in ("succeeded", "failed", "cancelled"):
        assert time.monotonic() < deadline, job
        time.sleep(0.1)
        job = get_job.sync(id=job.id, client=client)
    assert job.state.value == "succeeded", job
    return job


def job_on_a_still_edge(client: Client) -> None:
    rec = create.sync(client=client, body=CreateRecording(name="still edge", fps=100.0))
    edge = png_of(64, 32, lambda x, y: 40 if x < 32 else 200)
    for index in range(6):
        put_frame.sync(id=rec.id, index=index, client=client, body=File(payload=edge, file_name=f"{index}.png"))
    seal.sync(id=rec.id, client=client)
    # The edge is vertical at x = 32 (between columns 31 and 32): ROIs suggested on it measure x.
    found = suggest.sync(id=rec.id, client=client, count=2, along=16, across=16)
    assert isinstance(found, RoiSuggestions) and len(found.rois) == 2, found
    assert all(r.direction.value == "x" and abs(r.x + r.width / 2 - 32) <= 1 for r in found.rois), found.rois
    print(f"generated client: {len(found.rois)} ROIs suggested on the still edge at x = {found.edges[0].x0}")
    used(suggest)
    spec = JobSpec(recording_id=rec.id, rois=[RoiSpec(name="edge", x=16, y=8, width=32, height=16)], particles=2000)
    job = create_job.sync(client=client, body=spec, idempotency_key="ci-still-edge")
    assert isinstance(job, Job), job
    again = create_job.sync(client=client, body=spec, idempotency_key="ci-still-edge")
    assert again.id == job.id, (again.id, job.id)
    job = wait_succeeded(client, job)
    assert (job.progress.done, job.progress.total) == (6, 6), job.progress
    out = displacements.sync(id=job.id, client=client)
    assert isinstance(out, Displacements), out
    (series,) = out.series
    assert series.roi == "edge" and len(series.dx) == 6, series
    assert max(abs(v) for v in series.dx) < 0.2, series.dx  # Monte Carlo error ≈ 0.03 px at M = 2000
    spectra_out = spectra.sync(id=job.id, client=client)
    assert len(spectra_out) == 2 and all(isinstance(s, SeriesSpectrum) for s in spectra_out), spectra_out
    assert {s.direction.value for s in spectra_out} == {"x", "y"}, spectra_out
    assert len(spectra_out[0].frequencies_hz) == 5, spectra_out[0]  # 6 frames padded to 8
    freq = frequencies.sync(id=job.id, client=client)
    assert isinstance(freq, Frequencies) and abs(freq.resolution_hz - 100.0 / 6) < 1e-9, freq
    assert freq.peaks == [], freq.peaks  # a still edge has no resonance
    rep = report.sync(id=job.id, client=client)
    assert isinstance(rep, Report) and rep.modes == [] and len(rep.directions) == 1, rep
    table = export.sync(id=job.id, name="series.csv", client=client)
    assert isinstance(table, str), table
    rows = [line.split(",") for line in table.split("\r\n")[:-1]]
    assert rows[0] == ["time_s", "edge.dx_px", "edge.dy_px", "edge.std_x_px", "edge.std_y_px"], rows[0]
    assert [float(r[1]) for r in rows[1:]] == series.dx, (rows, series.dx)
    print(f"generated client: job {job.id} on a still edge, |dx| < 0.2 px over {len(series.dx)} frames; spectra, frequencies, report and series.csv read")
    still_job = job.id

    banded = JobSpec(
        recording_id=rec.id,
        rois=[RoiSpec(name="edge", x=16, y=8, width=32, height=16)],
        particles=2000,
        bands=[BandSpec(low_hz=10.0, high_hz=20.0, alpha=5.0)],
    )
    job = create_job.sync(client=client, body=banded)
    assert isinstance(job, Job), job
    job = wait_succeeded(client, job)
    out = displacements.sync(id=job.id, client=client)
    assert [s.band for s in out.series] == [None, 0], out.series
    strip = magnified.sync_detailed(id=job.id, client=client, band=0, roi="edge")
    assert strip.status_code == 200 and strip.content.startswith(b"\x89PNG"), strip.status_code
    print(f"generated client: job {job.id} magnified band 0: two series and a {len(strip.content)}-byte preview strip")
    uff = export.sync(id=job.id, name="results.uff", client=client)
    assert isinstance(uff, str) and uff.startswith("    -1\n  2411\n"), uff[:40]
    raw = lambda name: client.get_httpx_client().get(f"/v1/jobs/{job.id}/{name}").json()
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "results.uff")
        with open(path, "w") as f:
            f.write(uff)
        counts = uff_check.check(path, raw("displacements"), raw("spectra"), raw("report"), [r.to_dict() for r in banded.rois])
    print(f"generated client: job {job.id}'s results.uff read by pyuff, {counts[0]} records, each equal to the JSON")
    cmp = compare.sync(client=client, body=ComparisonRequest(job_a=still_job, job_b=job.id))
    assert isinstance(cmp, Comparison) and cmp.recording_id == rec.id, cmp
    assert {(e.roi, e.direction.value) for e in cmp.entries} == {("edge", "x"), ("edge", "y")}, cmp.entries
    print(f"generated client: compared jobs {still_job} and {job.id}: {len(cmp.entries)} entries")


USED = set()


def used(*operations) -> None:
    """Marks generated operation modules as driven (see `every_operation_was_driven`)."""
    USED.update(op.__name__ for op in operations)


def uploads_lists_events_cancel_delete_and_probes(client: Client) -> None:
    health = healthz.sync(client=client)
    assert isinstance(health, Health) and health.status == "ok", health
    ready = readyz.sync(client=client)
    assert isinstance(ready, Readiness) and ready.status == "ready", ready
    models = list_edge_models.sync(client=client)
    assert isinstance(models, EdgeModelList) and "builtin" in [m.name for m in models.items], models
    print(f"generated client: healthz, readyz, {len(models.items)} edge models")

    rec = create.sync(client=client, body=CreateRecording(name="uploads", fps=50.0))
    pngs = [gray_png(16, 8, 10 * i) for i in range(4)]
    added = post_frames.sync(
        id=rec.id,
        client=client,
        body=MultipartFrames(files=[File(payload=pngs[i], file_name=f"{i}.png", mime_type="image/png") for i in range(2)]),
    )
    assert isinstance(added, FramesAdded) and (added.added, added.frame_count) == (2, 2), added
    archive = io.BytesIO()
    with tarfile.open(fileobj=archive, mode="w") as tar:
        for i in (2, 3):
            info = tarfile.TarInfo(f"frame_{i}.png")
            info.size = len(pngs[i])
            tar.addfile(info, io.BytesIO(pngs[i]))
    added = post_archive.sync(id=rec.id, client=client, body=File(payload=archive.getvalue(), file_name="frames.tar"))
    assert isinstance(added, FramesAdded) and (added.added, added.frame_count) == (2, 4), added
    page = list_frames.sync(id=rec.id, client=client, limit=3, offset=1)
    assert isinstance(page, FramePage) and page.total == 4 and [f.index for f in page.items] == [1, 2, 3], page
    frame = get_frame.sync_detailed(id=rec.id, index=3, client=client)
    assert frame.status_code == 200 and frame.content == pngs[3], frame.status_code
    listed = list_recordings.sync(client=client, limit=500)
    assert isinstance(listed, RecordingPage) and listed.items[0].id == rec.id, listed.items[0]
    print(f"generated client: recording {rec.id}: 2 frames as multipart, 2 as tar, listed and read back")

    # A job on the still edge with many particles, cancelled at once.
    still = next(r for r in listed.items if r.name == "still edge")
    spec = JobSpec(recording_id=still.id, rois=[RoiSpec(name="edge", x=16, y=8, width=32, height=16)], particles=100000)
    job = create_job.sync(client=client, body=spec)
    stopped = cancel.sync(id=job.id, client=client)
    assert isinstance(stopped, Job) and (stopped.cancel_requested or stopped.state.value == "cancelled"), stopped
    deadline = time.monotonic() + 60
    while job.state.value not in ("succeeded", "failed", "cancelled"):
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
        job = get_job.sync(id=job.id, client=client)
    assert job.state.value == "cancelled", job
    stream = events.sync(id=job.id, client=client)
    assert isinstance(stream, str) and "event: state" in stream, stream
    last = json.loads([line for line in stream.splitlines() if line.startswith("data:")][-1][5:])
    assert last["state"] == "cancelled", last
    jobs = list_jobs.sync(client=client, state="cancelled")
    assert isinstance(jobs, JobPage) and [j.id for j in jobs.items] == [job.id], jobs
    print(f"generated client: job {job.id} cancelled, its event stream read to the end, found by state")

    gone = delete.sync_detailed(id=rec.id, client=client)
    assert gone.status_code == 204, gone.status_code
    missing = get.sync(id=rec.id, client=client)
    assert isinstance(missing, Problem) and missing.code.value == "recording_not_found", missing
    used(healthz, readyz, list_edge_models, post_frames, post_archive, list_frames, get_frame, list_recordings,
         cancel, events, list_jobs, delete)


def every_operation_was_driven() -> None:
    import hedpf_client.api as api
    import pkgutil

    every = {
        f"hedpf_client.api.{group.name}.{op.name}"
        for group in pkgutil.iter_modules(api.__path__)
        for op in pkgutil.iter_modules([os.path.join(api.__path__[0], group.name)])
    }
    left = sorted(every - USED)
    assert not left, f"operations the check does not drive: {left}"
    print(f"generated client: all {len(every)} operations driven")


def main(base_url: str) -> None:
    client = Client(base_url=base_url, raise_on_unexpected_status=True)
    created = create.sync(client=client, body=CreateRecording(name="generated client", fps=150.0))
    assert isinstance(created, Recording), created
    assert created.state.value == "open"
    for index in range(2):
        png = gray_png(32, 8, index * 40)
        stored = put_frame.sync(id=created.id, index=index, client=client, body=File(payload=png, file_name=f"{index}.png"))
        assert isinstance(stored, Frame), stored
        assert (stored.width, stored.height, stored.channels) == (32, 8, 1)
    sealed = seal.sync(id=created.id, client=client)
    assert isinstance(sealed, Recording) and sealed.state.value == "sealed", sealed
    fetched = get.sync(id=created.id, client=client)
    assert isinstance(fetched, Recording), fetched
    assert fetched.frame_count == 2 and fetched.width == 32 and fetched.height == 8, fetched
    print(f"generated client: created, uploaded, sealed and read back recording {fetched.id}")
    job_on_a_still_edge(client)
    used(create, put_frame, seal, get, create_job, get_job, displacements, spectra, frequencies, report, export,
         magnified, compare)
    uploads_lists_events_cancel_delete_and_probes(client)
    every_operation_was_driven()


if __name__ == "__main__":
    main(sys.argv[1])
