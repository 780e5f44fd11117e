"""The lab page in a real browser: Debian's Chromium driven by Playwright, against the real
`hedpf serve` on loopback, with every request to anywhere else blocked and counted.

create a recording -> upload part of a folder, then the whole folder (only the missing
frames go) -> seal -> suggested ROIs, accept one by clicking it, draw one by dragging ->
submit with a reference file of the beam's mode shapes -> follow the job -> read the
frequency table off the page and compare it with the truth (0.05 %) -> the series plot and
the MAC heat map are drawn -> compare with a second job -> /docs lists every operation ->
with keys, the page asks for one once. A screenshot of every view goes to SHOTS.

usage: browser_check.py URL KEYED_URL CHROMIUM SCENE_DIR SHOTS [BIG_SCENE_DIR]
"""

import io
import json
import math
import os
import sys
import tarfile
import tempfile
import time
import urllib.parse
import urllib.request

from playwright.sync_api import sync_playwright

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]

BETA = [1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349]


def mode_shape(k: int, xi: float) -> float:
    """A clamped-free Euler-Bernoulli beam's mode k at xi (0 clamp, 1 tip)."""
    b = BETA[k]
    sigma = (math.cosh(b) + math.cos(b)) / (math.sinh(b) + math.sin(b))
    return math.cosh(b * xi) - math.cos(b * xi) - sigma * (math.sinh(b * xi) - math.sin(b * xi))


def api(base: str, method: str, path: str, body=None, headers=None):
    data = json.dumps(body).encode() if isinstance(body, (dict, list)) else body
    req = urllib.request.Request(base + path, data=data, method=method, headers=headers or {})
    if isinstance(body, (dict, list)):
        req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=120) as r:
        text = r.read()
        return json.loads(text) if r.headers.get("Content-Type", "").startswith("application/json") else text


def wait_job(base: str, job_id: str, limit_s: float = 900) -> dict:
    deadline = time.monotonic() + limit_s
    while True:
        job = api(base, "GET", f"/v1/jobs/{job_id}")
        if job["state"] in ("succeeded", "failed", "cancelled"):
            return job
        assert time.monotonic() < deadline, job
        time.sleep(0.5)


class Guard:
    """Lets requests to loopback through and blocks (and records) every other one."""

    def __init__(self):
        self.blocked = []

    def __call__(self, route):
        host = urllib.parse.urlparse(route.request.url).hostname or ""
        local = host in ("127.0.0.1", "localhost", "::1") or route.request.url.startswith(("data:", "blob:", "about:"))
        if not local:
            self.blocked.append(route.request.url)
        try:
            route.continue_() if local else route.abort()
        except Exception:  # the page went on and dropped the request (an event stream)
            pass


def non_blank(page, selector: str) -> int:
    """Distinct colours on a canvas (a blank one has one)."""
    return page.eval_on_selector(selector, """c => {
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        const seen = new Set();
        for (let i = 0; i < d.length; i += 4 * 7) seen.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
        return seen.size;
    }""")


def click_image_point(page, x: float, y: float, button="left"):
    """A click at frame pixel (x, y) of the ROI editor, wherever it is zoomed or panned."""
    cx, cy = page.evaluate("([x, y]) => window.hedpfEditor.toClient(x, y)", [x, y])
    page.mouse.click(cx, cy, button=button)


def drag_image(page, x0, y0, x1, y1):
    a = page.evaluate("([x, y]) => window.hedpfEditor.toClient(x, y)", [x0, y0])
    b = page.evaluate("([x, y]) => window.hedpfEditor.toClient(x, y)", [x1, y1])
    page.mouse.move(*a)
    page.mouse.down()
    for t in (0.25, 0.5, 0.75, 1.0):
        page.mouse.move(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
    page.mouse.up()


def main(url, keyed_url, chromium, scene_dir, shots, big_dir=None):
    os.makedirs(shots, exist_ok=True)
    truth = json.load(open(os.path.join(scene_dir, "truth.json")))
    params = truth["parameters"]
    modes = [m["frequency_hz"] for m in params["modes"]]
    frames = sorted(f for f in os.listdir(scene_dir) if f.endswith(".png"))
    assert len(frames) == truth["frame_count"] >= 100, len(frames)
    guard = Guard()
    shot_names = []

    def shot(page, name, full=True):
        path = os.path.join(shots, name)
        page.screenshot(path=path, full_page=full)
        shot_names.append(name)

    with sync_playwright() as p, tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        context = p.chromium.launch_persistent_context(
            profile, executable_path=chromium, headless=True, args=FLAGS,
            viewport={"width": 1400, "height": 900}, accept_downloads=True)
        context.route("**/*", guard)
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.set_default_timeout(60_000)

        # Create.
        page.goto(url + "/")
        page.wait_for_selector("#create-recording")
        shot(page, "01-recordings.png")
        page.fill("#create-recording input[name=name]", "browser cantilever")
        page.fill("#create-recording input[name=fps]", str(truth["fps"]))
        page.fill("#create-recording input[name=pixel_size_mm]", "0.25")
        page.click("#create-recording button[type=submit]")
        page.wait_for_selector("#drop-zone")
        rec_id = page.evaluate("location.hash").split("/")[2]

        # Upload part of the folder as files (an upload cut short), then the whole folder.
        part = [os.path.join(scene_dir, f) for f in frames[:120]]
        page.set_input_files("#file-input", part)
        page.wait_for_selector("#upload-status.ok, #upload-status.error", timeout=300_000)
        assert "All 120 frames stored" in page.inner_text("#upload-status"), page.inner_text("#upload-status")
        page.set_input_files("#folder-input", scene_dir)
        page.wait_for_function(
            "() => { const s = document.querySelector('#upload-status'); return s && s.classList.contains('ok') && s.textContent.includes('All %d'); }" % len(frames),
            timeout=300_000)
        status = page.inner_text("#upload-status")
        assert f"({120} were already there, {len(frames) - 120} sent)" in status, status
        shot(page, "02-upload-resumed.png")
        stored = api(url, "GET", f"/v1/recordings/{rec_id}")
        assert stored["frame_count"] == len(frames), stored
        print(f"browser: uploaded {len(frames)} frames, the second pass sent only the {len(frames) - 120} missing")

        # Seal; the frame viewer.
        page.click("#seal")
        page.wait_for_selector("#recording-state.sealed")
        page.wait_for_selector("#roi-canvas")
        page.eval_on_selector("#frame-slider", "(s) => { s.value = 200; s.dispatchEvent(new Event('input')); }")
        page.wait_for_function("() => document.querySelector('.viewer .muted').textContent.startsWith('frame 200')")

        # Suggestions; accept the one nearest the tip by clicking it; draw one by dragging.
        page.click("#suggest")
        page.wait_for_function("() => document.querySelector('#suggest-note').textContent.includes('suggested along')")
        suggestions = page.evaluate("window.hedpfEditor.suggestions")
        assert len(suggestions) >= 2, suggestions
        shot(page, "03-suggested-rois.png")
        sides = [params["center_y"] + d * params["thickness_px"] / 2 for d in (-1, 1)]
        for s in suggestions:
            assert min(abs(s["y"] + s["height"] / 2 - y) for y in sides) <= 1, (s, sides)
        tip = max(suggestions, key=lambda s: s["x"])
        page.locator("#roi-canvas").scroll_into_view_if_needed()
        click_image_point(page, tip["x"] + tip["width"] / 2, tip["y"] + tip["height"] / 2)
        page.click("#drop-suggestions")
        mid = truth["rois"][len(truth["rois"]) // 2]
        drag_image(page, mid["x"], mid["y"], mid["x"] + mid["width"], mid["y"] + mid["height"])
        rois = page.evaluate("window.hedpfEditor.rois")
        assert len(rois) == 2, rois
        assert abs(rois[1]["x"] - mid["x"]) <= 1 and abs(rois[1]["width"] - mid["width"]) <= 2, (rois, mid)
        # Move it by dragging its inside, resize it by its right edge, and put both back.
        cy = mid["y"] + mid["height"] / 2
        drag_image(page, mid["x"] + 10, cy, mid["x"] + 40, cy)
        moved = page.evaluate("window.hedpfEditor.rois[1]")
        assert abs(moved["x"] - rois[1]["x"] - 30) <= 1 and moved["width"] == rois[1]["width"], (moved, rois[1])
        right = moved["x"] + moved["width"]
        drag_image(page, right, cy, right + 12, cy)
        wider = page.evaluate("window.hedpfEditor.rois[1]")
        assert abs(wider["width"] - moved["width"] - 12) <= 1 and wider["x"] == moved["x"], (wider, moved)
        page.fill("#roi-table tbody tr:nth-child(2) input.name", "mid")
        page.dispatch_event("#roi-table tbody tr:nth-child(2) input.name", "change")
        for key in ("x", "width"):
            page.fill(f"#roi-table tbody tr:nth-child(2) td:nth-child({2 if key == 'x' else 4}) input", str(rois[1][key]))
            page.dispatch_event(f"#roi-table tbody tr:nth-child(2) td:nth-child({2 if key == 'x' else 4}) input", "change")
        back = page.evaluate("window.hedpfEditor.rois[1]")
        assert (back["x"], back["width"], back["name"]) == (rois[1]["x"], rois[1]["width"], "mid"), back

        # An ROI across both sides of the beam: the job is refused, on that ROI.
        x0 = params["clamp_x"] + params["length_px"] * 0.3
        drag_image(page, x0, params["center_y"] - 20, x0 + 48, params["center_y"] + 20)
        assert len(page.evaluate("window.hedpfEditor.rois")) == 3
        page.click("#submit-job")
        page.wait_for_selector("#roi-table tbody tr.bad")
        bad = page.get_attribute("#roi-table tbody tr.bad", "data-roi")
        refusal = page.inner_text("#roi-table tbody tr.bad td.error")
        assert bad == page.evaluate("window.hedpfEditor.rois[2].name"), (bad, refusal)
        shot(page, "04-roi-refused.png")
        print(f"browser: an ROI across both sides of the beam was refused on that ROI: {refusal[:120]}")
        page.click("#roi-table tbody tr.bad button")

        # The reference: the beam's analytic mode shapes at the two ROIs' centres.
        rois = page.evaluate("window.hedpfEditor.rois")
        xis = [((r["x"] + r["width"] / 2) - params["clamp_x"]) / params["length_px"] for r in rois]
        reference = {"mode_shapes": [{"frequency_hz": f, "shape": [mode_shape(k, xi) for xi in xis]} for k, f in enumerate(modes)]}
        ref_path = os.path.join(shots, "..", "reference.json")
        json.dump(reference, open(ref_path, "w"))
        page.select_option("#reference-kind", "file")
        page.set_input_files("#job-setup input[type=file]", ref_path)
        shot(page, "05-job-form.png")
        page.click("#submit-job")
        page.wait_for_selector("#job-status")
        job_id = page.evaluate("location.hash").split("/")[2]
        page.wait_for_selector("#job-progress")
        shot(page, "06-job-progress.png", full=False)
        page.wait_for_selector("#job-state.succeeded", timeout=900_000)
        page.wait_for_selector("#results[data-drawn-ms]", timeout=120_000)

        # The frequency table, read off the page.
        found = [float(v) for v in page.eval_on_selector_all("#frequency-table td[data-hz]", "tds => tds.map(t => t.dataset.hz)")]
        shown = page.eval_on_selector_all("#frequency-table td[data-hz]", "tds => tds.map(t => t.textContent)")
        assert len(found) == len(modes), (found, modes)
        for f, want in zip(found, modes):
            assert abs(f - want) / want < 5e-4, f"{f} Hz on the page against {want} Hz"
        print("browser: frequency table " + ", ".join(f"{s} Hz" for s in shown)
              + " against truth " + ", ".join(f"{m} Hz" for m in modes) + " (each within 0.05 %)")
        series_colours = non_blank(page, "#series-plot canvas")
        mac_colours = non_blank(page, "#mac-heatmap")
        assert series_colours > 20 and mac_colours > 10, (series_colours, mac_colours)
        mac = api(url, "GET", f"/v1/jobs/{job_id}/report")["mac"]["values"]
        print(f"browser: series plot {series_colours} colours, MAC heat map {mac_colours} colours; "
              f"MAC diagonal {[round(mac[k][k], 4) for k in range(min(len(mac), len(mac[0])))]}")
        shot(page, "07-results.png")

        # A second job (PME, over the API) and the comparison view.
        spec = api(url, "GET", f"/v1/jobs/{job_id}")["spec"]
        # (With a magnified band around the second mode, so that its page has preview strips.)
        spec = {"recording_id": rec_id, "rois": spec["rois"], "method": "pme",
                "bands": [{"low_hz": 80.0, "high_hz": 110.0, "alpha": 5.0}]}
        other = api(url, "POST", "/v1/jobs", spec)
        assert wait_job(url, other["id"])["state"] == "succeeded"
        page.goto(f"{url}/#/job/{other['id']}")
        page.wait_for_function("() => { const i = document.querySelector('#magnified img'); return i && i.complete && i.naturalWidth > 0; }")
        strip = page.eval_on_selector("#magnified img", "i => [i.naturalWidth, i.naturalHeight]")
        page.locator("#magnified").scroll_into_view_if_needed()
        shot(page, "08-results-magnified.png")
        print(f"browser: the PME job's magnified band shows a {strip[0]}x{strip[1]} preview strip")
        page.goto(f"{url}/#/compare/{job_id}/{other['id']}")
        page.wait_for_selector("#comparison-table tbody tr")
        page.wait_for_selector("#compare-plot canvas")
        rows = page.eval_on_selector_all("#comparison-table tbody tr", "trs => trs.map(t => t.textContent)")
        shot(page, "09-compare.png")
        print(f"browser: comparison of hed-pf and pme: {len(rows)} rows")
        page.goto(f"{url}/#/jobs")
        page.wait_for_selector("#jobs tbody tr")
        shot(page, "10-jobs.png")

        # A Photron recording: its .cih and .mraw chosen together, sent as one upload.
        photron = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "photron")
        cih = os.path.join(photron, "data_showcase.cih")
        fields = dict(line.split(" : ", 1) for line in open(cih, errors="replace").read().splitlines() if " : " in line)
        # The saved frames' rate: the camera's rate over its save step (15000 / 100).
        fps = str(float(fields["Record Rate(fps)"]) / float(fields.get("Save Step", "1")))
        page.goto(url + "/")
        page.wait_for_selector("#create-recording")
        page.fill("#create-recording input[name=name]", "photron showcase")
        page.fill("#create-recording input[name=fps]", fps)
        page.click("#create-recording button[type=submit]")
        page.wait_for_selector("#file-input")
        page.set_input_files("#file-input", [cih, os.path.join(photron, "data_showcase.mraw")])
        page.wait_for_selector("#upload-status.ok, #upload-status.error", timeout=120_000)
        stored = page.inner_text("#upload-status")
        assert "Stored 75 frames" in stored, stored
        page.wait_for_function("() => document.querySelector('.viewer .muted').textContent.startsWith('frame 0 of 75')")
        shot(page, "11-photron-upload.png")
        print(f"browser: Photron .cih + .mraw uploaded from the page: {stored}")

        # /docs: Swagger UI from the binary, every operation listed.
        spec_doc = api(url, "GET", "/openapi.json")
        operations = sum(len([m for m in item if m in ("get", "put", "post", "delete")]) for item in spec_doc["paths"].values())
        page.goto(url + "/docs")
        page.wait_for_function(f"() => document.querySelectorAll('.opblock').length >= {operations}", timeout=60_000)
        listed = page.eval_on_selector_all(".opblock", "o => o.length")
        shot(page, "12-docs.png")
        print(f"browser: /docs lists {listed} of {operations} operations")

        # A 16-ROI, 1500-frame job: opening it to its plots drawn.
        if big_dir:
            big_job = big_job_on(url, big_dir)
            timings = []
            for _ in range(3):
                # A fresh load of the page at the job: scripts, documents, plots.
                page.goto("about:blank")
                page.goto(f"{url}/#/job/{big_job}")
                t = page.wait_for_function(
                    "id => window.hedpfTimings && window.hedpfTimings.job === id && window.hedpfTimings",
                    arg=big_job, timeout=120_000).json_value()
                assert (t["series"], t["frames"]) == (16, 1500), t
                timings.append((t["since_navigation_ms"], t["results_drawn_ms"]))
            zoom_ms = page_zoom_time(page)
            shot(page, "13-results-16-rois.png")
            best = min(timings)
            print(f"browser: 16 ROIs x 1500 frames: plots drawn {best[0]:.0f} ms after the page was opened at the job "
                  f"({best[1]:.0f} ms of it from the view's start; runs: "
                  + ", ".join(f"{a:.0f}" for a, _ in timings) + f" ms); a zoom redraw of the series plot {zoom_ms:.1f} ms")

        assert not errors, errors
        context.close()

    # With keys: the page asks once, then every call carries the key.
    with sync_playwright() as p, tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        context = p.chromium.launch_persistent_context(profile, executable_path=chromium, headless=True, args=FLAGS,
                                                       viewport={"width": 1200, "height": 700})
        context.route("**/*", guard)
        page = context.new_page()
        page.goto(keyed_url + "/")
        page.wait_for_selector("#key-dialog[open]")
        shot(page, "14-key-asked.png", full=False)
        page.fill("#key-input", "browser-key")
        page.click("#key-form button")
        page.wait_for_selector("#create-recording")
        page.reload()
        page.wait_for_selector("#create-recording")
        assert not page.is_visible("#key-dialog"), "asked twice"
        print("browser: with keys the page asked for one once, and kept it")
        context.close()

    assert not guard.blocked, f"requests left loopback: {guard.blocked}"
    print(f"browser: no request left loopback; screenshots in {shots}: {', '.join(shot_names)}")


def big_job_on(url: str, scene_dir: str) -> str:
    truth = json.load(open(os.path.join(scene_dir, "truth.json")))
    rec = api(url, "POST", "/v1/recordings", {"name": "16 ROIs", "fps": truth["fps"]})
    archive = io.BytesIO()
    with tarfile.open(fileobj=archive, mode="w") as tar:
        for f in sorted(f for f in os.listdir(scene_dir) if f.endswith(".png")):
            tar.add(os.path.join(scene_dir, f), arcname=f)
    api(url, "POST", f"/v1/recordings/{rec['id']}/frames", archive.getvalue(), {"Content-Type": "application/x-tar"})
    api(url, "POST", f"/v1/recordings/{rec['id']}/seal")
    rois = [{k: r[k] for k in ("name", "x", "y", "width", "height")} for r in truth["rois"]]
    job = api(url, "POST", "/v1/jobs", {"recording_id": rec["id"], "rois": rois, "method": "threshold"})
    assert wait_job(url, job["id"])["state"] == "succeeded"
    return job["id"]


def page_zoom_time(page) -> float:
    """Mean time of a uPlot redraw of the series plot at a new x range (a zoom)."""
    return page.evaluate("""async () => {
        const u = window.hedpfPlots.series;
        const [lo, hi] = [u.data[0][0], u.data[0][u.data[0].length - 1]];
        let draws = 0;
        u.hooks.draw = [...(u.hooks.draw || []), () => draws++];
        const t0 = performance.now();
        for (let i = 1; i <= 20; i++) {
            u.setScale('x', { min: lo + (hi - lo) * i / 60, max: hi - (hi - lo) * i / 60 });
            await null;  // uPlot commits a scale change in a microtask queued before this one
        }
        const ms = (performance.now() - t0) / 20;
        if (draws < 20) throw new Error(`only ${draws} redraws`);
        return ms;
    }""")


if __name__ == "__main__":
    main(*sys.argv[1:])
