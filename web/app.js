// hedpf's lab page: recordings (create, upload with resume, seal, view), ROIs on the first
// frame (draw, move, resize, suggested), the job form, live progress, and the results.
// Plain JavaScript with no build step; charts by the vendored uPlot. Every /v1 call goes
// through `call`, which sends the API key (when the service asks for one) as the bearer
// token, so images and event streams are fetched too, never loaded by URL.
"use strict";

// ---------------------------------------------------------------------------- helpers

const $ = (sel, root = document) => root.querySelector(sel);

/** An element: h("div", {class: "x", onclick: f}, child, "text", ...). */
function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k in el && typeof v !== "string") el[k] = v;
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

const fmtBytes = (n) => {
  if (n < 1024) return `${n} B`;
  const u = ["KiB", "MiB", "GiB", "TiB"];
  let i = -1;
  do { n /= 1024; i++; } while (n >= 1024 && i < u.length - 1);
  return `${n.toFixed(n < 10 ? 2 : 1)} ${u[i]}`;
};
const fmtDuration = (s) => {
  if (!isFinite(s) || s < 0) return "—";
  s = Math.round(s);
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${s % 60} s`;
  return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
};
const fmtTime = (t) => (t ? new Date(t).toLocaleString() : "—");
const fmtNum = (x, digits = 4) => (x === null || x === undefined || !isFinite(x) ? "—" : Number(x).toPrecision(digits));

/** Natural order of file names: frame_2 before frame_10. */
const natural = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" }).compare;

function randomKey() {
  if (crypto.randomUUID) return crypto.randomUUID();
  const b = crypto.getRandomValues(new Uint8Array(16));
  return Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
}

/** Replaces `el`'s children, leaving out the null ones (of conditional parts). */
function fill(el, ...kids) {
  el.replaceChildren(...kids.flat().filter((k) => k !== null && k !== undefined && k !== false));
}

function banner(text) {
  const el = $("#banner");
  el.textContent = text || "";
  el.hidden = !text;
}

// ---------------------------------------------------------------------------- the API

class Problem extends Error {
  constructor(status, body) {
    super(body && body.detail ? body.detail : `HTTP ${status}`);
    this.status = status;
    this.code = body && body.code;
    this.field = body && body.field;
    this.body = body;
  }
}

const auth = {
  key: localStorage.getItem("hedpf.key") || "",
  asking: null,
  headers() { return this.key ? { Authorization: `Bearer ${this.key}` } : {}; },
  /** Asks for a key once; every call waiting on a 401 shares the one dialog. */
  ask(message) {
    if (this.asking) return this.asking;
    const dialog = $("#key-dialog");
    $("#key-error").textContent = message || "";
    $("#key-input").value = "";
    this.asking = new Promise((resolve) => {
      dialog.addEventListener("close", () => {
        this.key = $("#key-input").value.trim();
        localStorage.setItem("hedpf.key", this.key);
        this.asking = null;
        showKeyState();
        resolve();
      }, { once: true });
    });
    dialog.showModal();
    return this.asking;
  },
  forget() { this.key = ""; localStorage.removeItem("hedpf.key"); showKeyState(); },
};

function showKeyState() {
  const el = $("#key-state");
  el.replaceChildren();
  if (auth.key) el.append("API key set ", h("button", { onclick: () => { auth.forget(); route(); } }, "Forget key"));
}

/** A /v1 call: JSON in and out by default; `raw` returns the Response. */
async function call(method, path, { json, body, headers, raw, signal } = {}) {
  for (let attempt = 0; ; attempt++) {
    const init = { method, headers: { ...auth.headers(), ...(headers || {}) }, signal };
    if (json !== undefined) {
      init.body = JSON.stringify(json);
      init.headers["Content-Type"] = "application/json";
    } else if (body !== undefined) init.body = body;
    const r = await fetch(path, init);
    if (r.status === 401 && attempt < 3) {
      const p = await r.json().catch(() => null);
      await auth.ask(auth.key ? (p && p.detail) || "That key was refused." : "");
      continue;
    }
    if (!r.ok) {
      let p = null;
      try { p = await r.json(); } catch (_) { /* not problem+json */ }
      throw new Problem(r.status, p);
    }
    if (raw) return r;
    if (r.status === 204) return null;
    return r.json();
  }
}

/**
 * A request with upload progress (fetch has none): resolves to the parsed JSON answer (or
 * null), rejects with a Problem. `onProgress(sent)` follows the body going out.
 */
function sendWithProgress(method, path, body, headers, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open(method, path);
    for (const [k, v] of Object.entries({ ...auth.headers(), ...headers })) xhr.setRequestHeader(k, v);
    xhr.upload.onprogress = (e) => onProgress(e.loaded);
    xhr.onload = () => {
      let p = null;
      try { p = JSON.parse(xhr.responseText); } catch (_) { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) resolve(p);
      else reject(new Problem(xhr.status, p));
    };
    xhr.onerror = () => reject(new Problem(0, { detail: "the connection failed" }));
    xhr.send(body);
  });
}

/** An image answer as something drawable. */
async function fetchBitmap(path) {
  const r = await call("GET", path, { raw: true });
  const blob = await r.blob();
  const url = URL.createObjectURL(blob);
  onLeave(() => URL.revokeObjectURL(url));
  return { bitmap: await createImageBitmap(blob), url, headers: r.headers };
}

async function download(path, name) {
  const r = await call("GET", path, { raw: true });
  const url = URL.createObjectURL(await r.blob());
  const a = h("a", { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/** Reads a server-sent event stream through fetch (so it carries the key). */
async function readEvents(path, onEvent, signal) {
  const r = await call("GET", path, { raw: true, signal, headers: { Accept: "text/event-stream" } });
  const reader = r.body.getReader();
  const decoder = new TextDecoder();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buf += decoder.decode(value, { stream: true });
    let cut;
    while ((cut = buf.indexOf("\n\n")) >= 0) {
      const block = buf.slice(0, cut);
      buf = buf.slice(cut + 2);
      let event = "message";
      const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) event = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
      }
      if (data.length) onEvent(event, JSON.parse(data.join("\n")));
    }
  }
}

// ---------------------------------------------------------------------------- routing

/** What the current view holds open (timers, streams, animations), closed on leaving it. */
let cleanups = [];
/** When the current view was asked for (its timings count from here). */
let routeStarted = 0;
const onLeave = (f) => cleanups.push(f);

async function route() {
  routeStarted = performance.now();
  for (const f of cleanups.splice(0)) { try { f(); } catch (_) { /* already closed */ } }
  banner("");
  const view = $("#view");
  const [path, query] = (location.hash.slice(1) || "/").split("?");
  const params = new URLSearchParams(query || "");
  const parts = path.split("/").filter(Boolean);
  try {
    if (parts.length === 0) await recordingsView(view, params);
    else if (parts[0] === "jobs") await jobsView(view, params);
    else if (parts[0] === "recording" && parts[1]) await recordingView(view, parts[1], params);
    else if (parts[0] === "job" && parts[1]) await jobView(view, parts[1]);
    else if (parts[0] === "compare" && parts[1] && parts[2]) await compareView(view, parts[1], parts[2]);
    else view.replaceChildren(h("p", {}, "No such page. ", h("a", { href: "#/" }, "Recordings")));
  } catch (e) {
    view.replaceChildren(h("p", { class: "error" }, e.message));
  }
}

window.addEventListener("hashchange", route);

// ---------------------------------------------------------------------------- recordings

const PAGE = 20;

function pager(total, offset, go) {
  return h("div", { class: "pager" },
    h("button", { disabled: offset === 0, onclick: () => go(Math.max(0, offset - PAGE)) }, "← Newer"),
    h("span", { class: "muted" }, total ? `${offset + 1}–${Math.min(total, offset + PAGE)} of ${total}` : "none yet"),
    h("button", { disabled: offset + PAGE >= total, onclick: () => go(offset + PAGE) }, "Older →"));
}

async function recordingsView(view, params) {
  const offset = Number(params.get("offset") || 0);
  const page = await call("GET", `/v1/recordings?limit=${PAGE}&offset=${offset}`);
  const error = h("p", { class: "error" });
  const form = h("form", { id: "create-recording", onsubmit: async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    const body = { name: f.get("name"), fps: Number(f.get("fps")) };
    if (f.get("pixel_size_mm")) body.pixel_size_mm = Number(f.get("pixel_size_mm"));
    if (f.get("notes")) body.notes = f.get("notes");
    try {
      const rec = await call("POST", "/v1/recordings", { json: body, headers: { "Idempotency-Key": form.dataset.key } });
      location.hash = `#/recording/${rec.id}`;
    } catch (err) { error.textContent = err.message; }
  } },
  h("div", { class: "row" },
    h("label", {}, "Name", h("input", { name: "name", required: true, placeholder: "beam test 3" })),
    h("label", {}, "Frame rate (fps)", h("input", { name: "fps", type: "number", step: "any", min: "0", required: true })),
    h("label", {}, "Pixel size (mm, optional)", h("input", { name: "pixel_size_mm", type: "number", step: "any", min: "0" })),
    h("label", {}, "Notes", h("input", { name: "notes" })),
    h("button", { class: "primary", type: "submit" }, "Create recording")),
  error);
  form.dataset.key = randomKey();
  view.replaceChildren(
    h("h1", {}, "Recordings"),
    h("section", { class: "card" }, h("h2", {}, "New recording"), form),
    h("section", { class: "card" },
      h("table", { id: "recordings" },
        h("thead", {}, h("tr", {}, ["Name", "State", "Frames", "Size", "fps", "Stored", "Created"].map((t) => h("th", {}, t)))),
        h("tbody", {}, page.items.map((r) => h("tr", { class: "clickable", onclick: () => (location.hash = `#/recording/${r.id}`) },
          h("td", {}, r.name), h("td", {}, h("span", { class: `state ${r.state}` }, r.state)),
          h("td", { class: "num" }, r.frame_count), h("td", {}, r.width ? `${r.width}×${r.height}` : "—"),
          h("td", { class: "num" }, r.fps), h("td", { class: "num" }, fmtBytes(r.bytes)), h("td", {}, fmtTime(r.created_at)))))),
      pager(page.total, offset, (o) => (location.hash = `#/?offset=${o}`))));
}

async function jobsView(view, params) {
  const offset = Number(params.get("offset") || 0);
  const page = await call("GET", `/v1/jobs?limit=${PAGE}&offset=${offset}`);
  const picked = new Set();
  const compare = h("button", { disabled: true, onclick: () => {
    const [a, b] = [...picked];
    location.hash = `#/compare/${a}/${b}`;
  } }, "Compare the two ticked");
  view.replaceChildren(
    h("h1", {}, "Jobs"),
    h("section", { class: "card" },
      h("table", { id: "jobs" },
        h("thead", {}, h("tr", {}, ["", "Job", "Method", "ROIs", "State", "Progress", "Created"].map((t) => h("th", {}, t)))),
        h("tbody", {}, page.items.map((j) => h("tr", {},
          h("td", {}, h("input", { type: "checkbox", disabled: j.state !== "succeeded", onchange: (e) => {
            if (e.target.checked) picked.add(j.id); else picked.delete(j.id);
            compare.disabled = picked.size !== 2;
          } })),
          h("td", {}, h("a", { href: `#/job/${j.id}` }, j.id)), h("td", {}, j.spec.method || "hed-pf"),
          h("td", { class: "num" }, j.spec.rois.length), h("td", {}, h("span", { class: `state ${j.state}` }, j.state)),
          h("td", {}, `${j.progress.stage} ${j.progress.done}/${j.progress.total}`), h("td", {}, fmtTime(j.created_at)))))),
      h("div", { class: "row" }, compare),
      pager(page.total, offset, (o) => (location.hash = `#/jobs?offset=${o}`))));
}

// ---------------------------------------------------------------------------- one recording

const IMAGE = /\.(png|tiff?|bmp|jpe?g)$/i;

/** Files from a drop, folders walked. */
async function droppedFiles(items) {
  const out = [];
  const walk = async (entry) => {
    if (entry.isFile) out.push(await new Promise((ok, bad) => entry.file(ok, bad)));
    else if (entry.isDirectory) {
      const reader = entry.createReader();
      for (;;) {
        const batch = await new Promise((ok, bad) => reader.readEntries(ok, bad));
        if (!batch.length) break;
        for (const e of batch) await walk(e);
      }
    }
  };
  const entries = [...items].map((i) => i.webkitGetAsEntry && i.webkitGetAsEntry()).filter(Boolean);
  for (const e of entries) await walk(e);
  return out;
}

async function sha256Hex(file) {
  if (!crypto.subtle) return null;
  const d = await crypto.subtle.digest("SHA-256", await file.arrayBuffer());
  return Array.from(new Uint8Array(d), (x) => x.toString(16).padStart(2, "0")).join("");
}

/** The upload card: frames by per-frame PUT (resumable), camera files by one multipart POST. */
function uploadCard(rec, onChange) {
  const status = h("div", { id: "upload-status" });
  const files = h("div", { class: "files" });
  const bar = h("progress", { max: 1, value: 0, id: "upload-progress" });
  const line = h("div", { class: "progress-line" });
  const folder = h("input", { type: "file", webkitdirectory: true, multiple: true, id: "folder-input", onchange: (e) => start([...e.target.files]) });
  const picker = h("input", { type: "file", multiple: true, id: "file-input", onchange: (e) => start([...e.target.files]) });
  const drop = h("div", { class: "drop", id: "drop-zone" },
    "Drop a folder of frames (PNG, TIFF, BMP, JPEG), a Photron .cih/.cihx with its .mraw, or a Phantom .cine here",
    h("div", { class: "row", style: "justify-content:center;margin-top:.6em" },
      h("label", {}, "A folder of frames", folder), h("label", {}, "Files", picker)));
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", async (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    start(await droppedFiles(e.dataTransfer.items));
  });
  let busy = false;
  let cancelled = false;
  const stop = h("button", { hidden: true, onclick: () => { cancelled = true; } }, "Stop upload");
  onLeave(() => { cancelled = true; });

  function show(sent, total, framesDone, frameTotal, t0) {
    const dt = (performance.now() - t0) / 1000;
    const rate = sent / Math.max(dt, 1e-3);
    bar.max = Math.max(total, 1);
    bar.value = sent;
    line.replaceChildren(
      h("span", {}, `${fmtBytes(sent)} of ${fmtBytes(total)}`),
      h("span", {}, `frames ${framesDone} of ${frameTotal}`),
      h("span", {}, `${fmtBytes(rate)}/s`),
      h("span", {}, `time left ${fmtDuration((total - sent) / rate)}`));
  }

  async function start(list) {
    if (busy || !list.length) return;
    busy = true;
    cancelled = false;
    stop.hidden = false;
    status.className = "";
    files.replaceChildren();
    try {
      const camera = list.filter((f) => /\.(cihx?|mraw|cine)$/i.test(f.name));
      if (camera.length) await uploadCamera(camera);
      else await uploadFrames(list.filter((f) => IMAGE.test(f.name)).sort((a, b) => natural(a.webkitRelativePath || a.name, b.webkitRelativePath || b.name)));
    } catch (e) {
      status.className = "error";
      status.textContent = `${e.message}${e.code ? ` (${e.code})` : ""}. What was stored is kept: choose the same files again to send the rest.`;
    } finally {
      busy = false;
      stop.hidden = true;
      onChange();
    }
  }

  async function uploadCamera(list) {
    const form = new FormData();
    const cine = list.find((f) => /\.cine$/i.test(f.name));
    if (cine) form.append("cine", cine, cine.name);
    else for (const f of list) form.append("files", f, f.name);
    const total = list.reduce((s, f) => s + f.size, 0);
    const t0 = performance.now();
    files.append(...list.map((f) => h("div", {}, h("span", {}, f.name), h("span", {}, fmtBytes(f.size)))));
    status.textContent = "Sending the camera files…";
    const added = await sendWithProgress("POST", `/v1/recordings/${rec.id}/frames`, form, {}, (sent) => show(sent, total, 0, "?", t0));
    show(total, total, added.frame_count, added.frame_count, t0);
    status.className = "ok";
    status.textContent = `Stored ${added.added} frames (${added.frame_count} in all).`;
  }

  async function uploadFrames(list) {
    if (!list.length) throw new Problem(0, { detail: "no image files among those chosen" });
    status.textContent = "Asking which frames are already stored…";
    const stored = new Map();
    for (let offset = 0; ; offset += 500) {
      const page = await call("GET", `/v1/recordings/${rec.id}/frames?limit=500&offset=${offset}`);
      for (const f of page.items) stored.set(f.index, f);
      if (offset + 500 >= page.total) break;
    }
    const todo = [];
    let already = 0;
    for (let i = 0; i < list.length; i++) {
      const s = stored.get(i);
      if (s && s.size === list[i].size) {
        const hash = await sha256Hex(list[i]);
        if (hash === null || hash === s.sha256) { already++; continue; }
      }
      todo.push(i);
    }
    const total = todo.reduce((s, i) => s + list[i].size, 0);
    const t0 = performance.now();
    let sent = 0;
    let done = 0;
    const inFlight = new Map();
    status.textContent = already
      ? `Resuming: ${already} of ${list.length} frames are already stored; sending the ${todo.length} missing.`
      : `Sending ${todo.length} frames…`;
    const rows = new Map();
    const row = (i, text, cls) => {
      let r = rows.get(i);
      if (!r) {
        r = h("div", {}, h("span", {}, list[i].webkitRelativePath || list[i].name), h("span", {}));
        rows.set(i, r);
        files.prepend(r);
        while (files.childElementCount > 40) files.lastChild.remove();
      }
      r.lastChild.textContent = text;
      r.lastChild.className = cls || "";
    };
    const tick = () => show(sent + [...inFlight.values()].reduce((a, b) => a + b, 0), total, already + done, list.length, t0);
    let next = 0;
    const worker = async () => {
      while (next < todo.length && !cancelled) {
        const i = todo[next++];
        row(i, "sending");
        inFlight.set(i, 0);
        const headers = { "Content-Type": "application/octet-stream" };
        await sendWithProgress("PUT", `/v1/recordings/${rec.id}/frames/${i}`, list[i], headers, (n) => {
          inFlight.set(i, n);
          row(i, `${Math.round((100 * n) / Math.max(1, list[i].size))} % of ${fmtBytes(list[i].size)}`);
          tick();
        });
        inFlight.delete(i);
        sent += list[i].size;
        done++;
        row(i, fmtBytes(list[i].size), "ok");
        tick();
      }
    };
    tick();
    await Promise.all([0, 1, 2, 3].map(worker));
    if (cancelled) throw new Problem(0, { detail: `stopped after ${already + done} of ${list.length} frames` });
    status.className = "ok";
    status.textContent = `All ${list.length} frames stored (${already} were already there, ${done} sent).`;
  }

  return h("section", { class: "card", id: "upload" }, h("h2", {}, "Upload frames"), drop, bar, line, stop, status, files);
}

function frameViewer(rec) {
  const img = h("img", { id: "frame-image", alt: "frame" });
  const label = h("span", { class: "muted" });
  let want = 0;
  let loading = false;
  let shownUrl = null;
  onLeave(() => shownUrl && URL.revokeObjectURL(shownUrl));
  const load = async () => {
    if (loading) return;
    loading = true;
    try {
      while (true) {
        const i = want;
        const r = await call("GET", `/v1/recordings/${rec.id}/frames/${i}`, { raw: true });
        const url = URL.createObjectURL(await r.blob());
        if (shownUrl) URL.revokeObjectURL(shownUrl);
        shownUrl = url;
        img.src = url;
        label.textContent = `frame ${i} of ${rec.frame_count} (t = ${(i / rec.fps).toFixed(4)} s)`;
        if (want === i) break;
      }
    } catch (e) { label.textContent = e.message; } finally { loading = false; }
  };
  const slider = h("input", { type: "range", min: 0, max: Math.max(0, rec.frame_count - 1), value: 0, id: "frame-slider", style: "width:100%",
    oninput: (e) => { want = Number(e.target.value); load(); } });
  if (rec.frame_count) load();
  return h("section", { class: "card viewer" }, h("h2", {}, "Frames"), slider, label, h("div", {}, img));
}

async function recordingView(view, id, params) {
  const rec = await call("GET", `/v1/recordings/${id}`);
  const seal = h("button", { class: "primary", id: "seal", onclick: async () => {
    try { await call("POST", `/v1/recordings/${id}/seal`); route(); } catch (e) { banner(e.message); }
  } }, "Seal");
  const del = h("button", { class: "danger", onclick: async () => {
    if (!confirm(`Delete recording ${rec.name} and its frames?`)) return;
    try { await call("DELETE", `/v1/recordings/${id}`); location.hash = "#/"; } catch (e) { banner(e.message); }
  } }, "Delete");
  const facts = h("div", { class: "progress-line" });
  const warnings = h("div");
  const showFacts = (r) => {
    seal.disabled = r.state !== "open" || r.frame_count === 0;
    fill(facts,
      h("span", { id: "frame-count" }, `${r.frame_count} frames`),
      h("span", {}, r.width ? `${r.width}×${r.height} px` : "no frames yet"),
      h("span", {}, `${r.fps} fps`), r.pixel_size_mm ? h("span", {}, `${r.pixel_size_mm} mm/px`) : null,
      h("span", {}, fmtBytes(r.bytes)), h("span", { class: "muted" }, r.id));
    fill(warnings, (r.warnings || []).map((w) => h("p", { class: "warn" }, w.detail || JSON.stringify(w))));
  };
  showFacts(rec);
  const info = h("section", { class: "card" },
    h("h1", {}, rec.name, " ", h("span", { class: `state ${rec.state}`, id: "recording-state" }, rec.state)),
    facts, warnings, h("div", { class: "row" }, seal, del));
  const parts = [info];
  let viewer = frameViewer(rec);
  // After an upload: the facts and the frame viewer anew (the upload's report stays).
  if (rec.state === "open") parts.push(uploadCard(rec, () => call("GET", `/v1/recordings/${id}`).then((r) => {
    showFacts(r);
    const fresh = frameViewer(r);
    viewer.replaceWith(fresh);
    viewer = fresh;
  }).catch((e) => banner(e.message))));
  parts.push(viewer);
  if (rec.state === "sealed") parts.push(await jobSetup(rec, params));
  const jobs = await call("GET", `/v1/jobs?recording_id=${id}&limit=50`);
  if (jobs.items.length) parts.push(h("section", { class: "card" }, h("h2", {}, "Jobs on this recording"),
    h("table", {}, h("tbody", {}, jobs.items.map((j) => h("tr", {},
      h("td", {}, h("a", { href: `#/job/${j.id}` }, j.id)), h("td", {}, j.spec.method || "hed-pf"),
      h("td", {}, `${j.spec.rois.length} ROIs`), h("td", {}, h("span", { class: `state ${j.state}` }, j.state)), h("td", {}, fmtTime(j.created_at))))))));
  view.replaceChildren(...parts);
}

// ---------------------------------------------------------------------------- ROI editor

/** Rectangles over the first frame, at native resolution, with zoom and pan. */
class RoiEditor {
  constructor(canvas, bitmap, onChange) {
    this.canvas = canvas;
    this.bitmap = bitmap;
    this.onChange = onChange;
    this.rois = [];
    this.suggestions = [];
    this.errors = new Map(); // ROI index → message
    this.selected = -1;
    this.scale = 1;
    this.ox = 0;
    this.oy = 0;
    this.drag = null;
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.move(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("wheel", (e) => this.wheel(e), { passive: false });
    canvas.addEventListener("contextmenu", (e) => e.preventDefault());
    // Fitted once it is laid out (it is built before it joins the page).
    this.fitted = false;
    this.resizer = new ResizeObserver(() => {
      const [w, hgt] = this.size();
      if (!this.fitted && w > 1 && hgt > 1) {
        this.fitted = true;
        this.fit();
      } else this.draw();
    });
    this.resizer.observe(canvas);
    onLeave(() => this.resizer.disconnect());
  }
  size() {
    const r = this.canvas.getBoundingClientRect();
    return [Math.max(1, r.width), Math.max(1, r.height)];
  }
  fit() {
    const [w, h] = this.size();
    this.scale = Math.min(w / this.bitmap.width, h / this.bitmap.height);
    this.ox = (this.bitmap.width - w / this.scale) / 2;
    this.oy = (this.bitmap.height - h / this.scale) / 2;
    this.draw();
  }
  native() {
    const [w, h] = this.size();
    const [cx, cy] = [this.ox + w / 2 / this.scale, this.oy + h / 2 / this.scale];
    this.scale = 1;
    this.ox = cx - w / 2;
    this.oy = cy - h / 2;
    this.draw();
  }
  /** Where frame pixel (x, y) is on the screen (for tests that click the frame). */
  toClient(x, y) {
    const r = this.canvas.getBoundingClientRect();
    return [r.left + (x - this.ox) * this.scale, r.top + (y - this.oy) * this.scale];
  }
  toImage(e) {
    const r = this.canvas.getBoundingClientRect();
    return [this.ox + (e.clientX - r.left) / this.scale, this.oy + (e.clientY - r.top) / this.scale];
  }
  hit(list, x, y) {
    for (let i = list.length - 1; i >= 0; i--) {
      const r = list[i];
      if (x >= r.x && x <= r.x + r.width && y >= r.y && y <= r.y + r.height) return i;
    }
    return -1;
  }
  handle(x, y) {
    const r = this.rois[this.selected];
    if (!r) return null;
    const tol = 6 / this.scale;
    const near = (a, b) => Math.abs(a - b) <= tol;
    const l = near(x, r.x), rt = near(x, r.x + r.width), t = near(y, r.y), b = near(y, r.y + r.height);
    const inX = x >= r.x - tol && x <= r.x + r.width + tol, inY = y >= r.y - tol && y <= r.y + r.height + tol;
    if (!inX || !inY) return null;
    const edges = { l: l, r: rt && !l, t: t, b: b && !t };
    return edges.l || edges.r || edges.t || edges.b ? edges : null;
  }
  down(e) {
    this.canvas.setPointerCapture(e.pointerId);
    const [x, y] = this.toImage(e);
    if (e.button !== 0 || e.shiftKey) {
      this.drag = { kind: "pan", sx: e.clientX, sy: e.clientY, ox: this.ox, oy: this.oy };
      return;
    }
    const edges = this.handle(x, y);
    if (edges) {
      this.drag = { kind: "resize", edges, start: { ...this.rois[this.selected] } };
      return;
    }
    const i = this.hit(this.rois, x, y);
    if (i >= 0) {
      this.selected = i;
      this.drag = { kind: "move", dx: x - this.rois[i].x, dy: y - this.rois[i].y };
      this.changed();
      return;
    }
    const s = this.hit(this.suggestions, x, y);
    if (s >= 0) {
      this.accept(s);
      return;
    }
    this.drag = { kind: "draw", x0: x, y0: y };
  }
  move(e) {
    const d = this.drag;
    const [x, y] = this.toImage(e);
    if (!d) {
      const edges = this.handle(x, y);
      this.canvas.style.cursor = edges ? ((edges.l || edges.r) && (edges.t || edges.b) ? "nwse-resize" : edges.l || edges.r ? "ew-resize" : "ns-resize")
        : this.hit(this.rois, x, y) >= 0 ? "move" : this.hit(this.suggestions, x, y) >= 0 ? "copy" : "crosshair";
      return;
    }
    const W = this.bitmap.width, H = this.bitmap.height;
    const clampX = (v) => Math.min(W, Math.max(0, Math.round(v))), clampY = (v) => Math.min(H, Math.max(0, Math.round(v)));
    if (d.kind === "pan") {
      this.ox = d.ox - (e.clientX - d.sx) / this.scale;
      this.oy = d.oy - (e.clientY - d.sy) / this.scale;
    } else if (d.kind === "move") {
      const r = this.rois[this.selected];
      r.x = Math.min(W - r.width, Math.max(0, Math.round(x - d.dx)));
      r.y = Math.min(H - r.height, Math.max(0, Math.round(y - d.dy)));
      this.errors.delete(this.selected);
    } else if (d.kind === "resize") {
      const r = this.rois[this.selected], s = d.start;
      let [x0, y0, x1, y1] = [s.x, s.y, s.x + s.width, s.y + s.height];
      if (d.edges.l) x0 = Math.min(clampX(x), x1 - 4);
      if (d.edges.r) x1 = Math.max(clampX(x), x0 + 4);
      if (d.edges.t) y0 = Math.min(clampY(y), y1 - 4);
      if (d.edges.b) y1 = Math.max(clampY(y), y0 + 4);
      Object.assign(r, { x: x0, y: y0, width: x1 - x0, height: y1 - y0 });
      this.errors.delete(this.selected);
    } else if (d.kind === "draw") {
      d.x1 = x;
      d.y1 = y;
    }
    this.draw();
  }
  up() {
    const d = this.drag;
    this.drag = null;
    if (d && d.kind === "draw" && d.x1 !== undefined) {
      const W = this.bitmap.width, H = this.bitmap.height;
      const x0 = Math.max(0, Math.round(Math.min(d.x0, d.x1))), y0 = Math.max(0, Math.round(Math.min(d.y0, d.y1)));
      const x1 = Math.min(W, Math.round(Math.max(d.x0, d.x1))), y1 = Math.min(H, Math.round(Math.max(d.y0, d.y1)));
      if (x1 - x0 >= 4 && y1 - y0 >= 4) {
        this.rois.push({ name: this.freshName(), x: x0, y: y0, width: x1 - x0, height: y1 - y0 });
        this.selected = this.rois.length - 1;
      }
    }
    this.changed();
  }
  wheel(e) {
    e.preventDefault();
    const [x, y] = this.toImage(e);
    const f = Math.exp(-e.deltaY * 0.0015);
    this.scale = Math.min(32, Math.max(0.05, this.scale * f));
    const r = this.canvas.getBoundingClientRect();
    this.ox = x - (e.clientX - r.left) / this.scale;
    this.oy = y - (e.clientY - r.top) / this.scale;
    this.draw();
  }
  freshName() {
    const names = new Set(this.rois.map((r) => r.name));
    for (let i = this.rois.length + 1; ; i++) if (!names.has(`roi_${String(i).padStart(2, "0")}`)) return `roi_${String(i).padStart(2, "0")}`;
  }
  accept(i) {
    const s = this.suggestions.splice(i, 1)[0];
    const names = new Set(this.rois.map((r) => r.name));
    const name = names.has(s.name) ? this.freshName() : s.name;
    this.rois.push({ name, x: s.x, y: s.y, width: s.width, height: s.height, direction: s.direction });
    this.selected = this.rois.length - 1;
    this.changed();
  }
  remove(i) {
    this.rois.splice(i, 1);
    const errors = new Map();
    for (const [k, v] of this.errors) if (k !== i) errors.set(k > i ? k - 1 : k, v);
    this.errors = errors;
    this.selected = -1;
    this.changed();
  }
  changed() {
    this.draw();
    this.onChange();
  }
  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const [w, hgt] = this.size();
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(hgt * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(hgt * dpr);
    }
    const ctx = c.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#222";
    ctx.fillRect(0, 0, c.width, c.height);
    const k = dpr * this.scale;
    ctx.setTransform(k, 0, 0, k, -this.ox * k, -this.oy * k);
    ctx.imageSmoothingEnabled = this.scale < 1;
    ctx.drawImage(this.bitmap, 0, 0);
    const px = 1 / this.scale;
    ctx.font = `${12 * px}px system-ui, sans-serif`;
    ctx.textBaseline = "bottom";
    ctx.setLineDash([5 * px, 4 * px]);
    ctx.lineWidth = 1.5 * px;
    for (const s of this.suggestions) {
      ctx.strokeStyle = "#ffd54f";
      ctx.strokeRect(s.x, s.y, s.width, s.height);
    }
    ctx.setLineDash([]);
    this.rois.forEach((r, i) => {
      const bad = this.errors.has(i);
      ctx.strokeStyle = bad ? "#ff5252" : i === this.selected ? "#40c4ff" : "#69f0ae";
      ctx.lineWidth = (i === this.selected ? 2.5 : 1.5) * px;
      ctx.strokeRect(r.x, r.y, r.width, r.height);
      ctx.fillStyle = ctx.strokeStyle;
      ctx.fillText(bad ? `${r.name}: refused` : r.name, r.x, r.y - 2 * px);
      if (i === this.selected) {
        for (const [hx, hy] of [[r.x, r.y], [r.x + r.width, r.y], [r.x, r.y + r.height], [r.x + r.width, r.y + r.height]]) {
          ctx.fillRect(hx - 3 * px, hy - 3 * px, 6 * px, 6 * px);
        }
      }
    });
    const d = this.drag;
    if (d && d.kind === "draw" && d.x1 !== undefined) {
      ctx.strokeStyle = "#40c4ff";
      ctx.strokeRect(Math.min(d.x0, d.x1), Math.min(d.y0, d.y1), Math.abs(d.x1 - d.x0), Math.abs(d.y1 - d.y0));
    }
  }
}

/** The ROI table beside the editor: name, x, y, width, height editable; delete. */
function roiTable(editor) {
  const body = h("tbody");
  const num = (r, key, i) => h("input", { type: "number", value: r[key], min: key === "width" || key === "height" ? 1 : 0, onchange: (e) => {
    r[key] = Math.max(0, Math.round(Number(e.target.value)));
    editor.errors.delete(i);
    editor.changed();
  } });
  const render = () => {
    body.replaceChildren(...editor.rois.map((r, i) => h("tr", { class: [editor.errors.has(i) ? "bad" : "", i === editor.selected ? "selected" : ""].join(" "), dataset: { roi: r.name } },
      h("td", {}, h("input", { class: "name", value: r.name, onchange: (e) => { r.name = e.target.value.trim() || r.name; editor.changed(); } })),
      h("td", {}, num(r, "x", i)), h("td", {}, num(r, "y", i)), h("td", {}, num(r, "width", i)), h("td", {}, num(r, "height", i)),
      h("td", {}, h("button", { onclick: () => editor.remove(i), title: "Delete" }, "✕")),
      h("td", { class: "error" }, editor.errors.get(i) || ""))));
  };
  return { render, el: h("table", { class: "roi-table", id: "roi-table" },
    h("thead", {}, h("tr", {}, ["Name", "x", "y", "Width", "Height", "", ""].map((t) => h("th", {}, t)))), body) };
}

// ---------------------------------------------------------------------------- job form

async function jobSetup(rec, params) {
  const first = await fetchBitmap(`/v1/recordings/${rec.id}/frames/0`);
  const models = await call("GET", "/v1/edge-models").catch(() => ({ items: [{ name: "builtin", ready: true }] }));
  const canvas = h("canvas", { id: "roi-canvas" });
  let table;
  const editor = new RoiEditor(canvas, first.bitmap, () => { table.render(); submit.disabled = editor.rois.length === 0; });
  table = roiTable(editor);
  const note = h("span", { class: "muted", id: "suggest-note" });
  const count = h("input", { type: "number", value: 8, min: 1, max: 64, id: "suggest-count" });
  const along = h("input", { type: "number", value: 48, min: 8, max: 1024 });
  const across = h("input", { type: "number", value: 32, min: 8, max: 1024 });
  const modelSelect = h("select", { name: "edge_model", id: "edge-model" }, models.items.map((m) =>
    h("option", { value: m.name, disabled: !m.ready, selected: m.name === "builtin" }, m.ready ? m.name : `${m.name} (not ready)`)));
  const suggest = async () => {
    note.textContent = "Looking for straight edges…";
    try {
      const q = new URLSearchParams({ count: count.value, along: along.value, across: across.value, edge_model: modelSelect.value });
      const s = await call("GET", `/v1/recordings/${rec.id}/roi-suggestions?${q}`);
      editor.suggestions = s.rois;
      editor.draw();
      note.textContent = `${s.rois.length} suggested along ${s.edges.length} straight edges` +
        (s.passed_over ? ` (${s.passed_over} places passed over: the ROI would cover two edges)` : "") + ". Click a dashed box to accept it.";
    } catch (e) { note.textContent = e.message; }
  };
  const tools = h("div", { class: "editor-tools" },
    h("button", { onclick: () => editor.fit() }, "Fit"), h("button", { onclick: () => editor.native() }, "1:1"),
    h("span", { class: "muted" }, "Drag to draw; drag a box to move it, its edges to resize; wheel to zoom; shift-drag or right-drag to pan."),
    h("span", { style: "flex:1" }),
    h("label", {}, "Suggest", count), h("label", {}, "along (px)", along), h("label", {}, "across (px)", across),
    h("button", { id: "suggest", onclick: suggest }, "Suggest ROIs"),
    h("button", { id: "accept-all", onclick: () => { while (editor.suggestions.length) editor.accept(0); } }, "Accept all"),
    h("button", { id: "drop-suggestions", onclick: () => { editor.suggestions = []; editor.draw(); } }, "Drop suggestions"));
  window.hedpfEditor = editor;
  onLeave(() => { if (window.hedpfEditor === editor) delete window.hedpfEditor; });

  // From a failed job: its ROIs back in the editor, the refused one marked.
  const from = params.get("from");
  if (from) {
    try {
      const job = await call("GET", `/v1/jobs/${from}`);
      editor.rois = job.spec.rois.map((r) => ({ ...r }));
      if (job.error) markRefusal(editor, job.error.detail, null);
    } catch (_) { /* a job since deleted */ }
  }

  const bands = h("tbody");
  const addBand = (b = { low_hz: "", high_hz: "", alpha: 10 }) => {
    const tr = h("tr", {},
      ...["low_hz", "high_hz", "alpha"].map((k) => h("td", {}, h("input", { type: "number", step: "any", min: 0, value: b[k], dataset: { key: k } }))),
      h("td", {}, h("button", { type: "button", onclick: () => tr.remove() }, "✕")));
    bands.append(tr);
  };
  const refKind = h("select", { name: "reference", id: "reference-kind", onchange: () => showRef() },
    h("option", { value: "" }, "none"), h("option", { value: "cantilever" }, "cantilever beam"), h("option", { value: "file" }, "mode shapes / series from a file"));
  const beam = h("div", { class: "row", hidden: true },
    ...[["length_m", "Length (m)"], ["youngs_modulus_pa", "Young's modulus (Pa)"], ["density_kg_m3", "Density (kg/m³)"],
      ["width_m", "Section width (m)"], ["height_m", "Section depth (m)"], ["metres_per_px", "Metres per pixel"]].map(([k, t]) =>
      h("label", {}, t, h("input", { type: "number", step: "any", min: 0, dataset: { key: k } }))));
  const refFile = h("input", { type: "file", accept: ".json,application/json", hidden: true });
  const showRef = () => { beam.hidden = refKind.value !== "cantilever"; refFile.hidden = refKind.value !== "file"; };
  const formError = h("p", { class: "error", id: "job-error" });
  let key = randomKey();
  const submit = h("button", { class: "primary", id: "submit-job", disabled: editor.rois.length === 0 }, "Submit job");
  const form = h("form", { id: "job-form", onsubmit: async (e) => {
    e.preventDefault();
    formError.textContent = "";
    const f = new FormData(form);
    const spec = {
      recording_id: rec.id,
      rois: editor.rois.map((r) => ({ name: r.name, x: r.x, y: r.y, width: r.width, height: r.height, ...(r.direction ? { direction: r.direction } : {}) })),
      method: f.get("method"),
      edge_model: modelSelect.value,
      seed: Number(f.get("seed")),
      max_modes: Number(f.get("max_modes")),
      bands: [...bands.children].map((tr) => Object.fromEntries([...tr.querySelectorAll("input")].map((i) => [i.dataset.key, Number(i.value)])))
        .filter((b) => b.high_hz > 0),
    };
    if (spec.method === "hed-pf") spec.particles = Number(f.get("particles"));
    try {
      if (refKind.value === "cantilever") {
        const v = Object.fromEntries([...beam.querySelectorAll("input")].map((i) => [i.dataset.key, Number(i.value)]));
        spec.reference = { cantilever: { length_m: v.length_m, youngs_modulus_pa: v.youngs_modulus_pa, density_kg_m3: v.density_kg_m3,
          section: { shape: "rectangle", width_m: v.width_m, height_m: v.height_m }, ...(v.metres_per_px ? { metres_per_px: v.metres_per_px } : {}) } };
      } else if (refKind.value === "file") {
        if (!refFile.files[0]) throw new Problem(0, { detail: "choose the reference file" });
        const r = JSON.parse(await refFile.files[0].text());
        spec.reference = r.reference || r;
      }
      submit.disabled = true;
      const job = await call("POST", "/v1/jobs", { json: spec, headers: { "Idempotency-Key": key } });
      key = randomKey();
      location.hash = `#/job/${job.id}`;
    } catch (err) {
      submit.disabled = false;
      if (err instanceof SyntaxError) formError.textContent = `The reference file is not JSON: ${err.message}`;
      else if (!markRefusal(editor, err.message, err.field)) formError.textContent = `${err.message}${err.code ? ` (${err.code})` : ""}`;
      else formError.textContent = "The job was refused: see the ROI marked in red.";
      editor.changed();
    }
  } },
  h("div", { class: "row" },
    h("label", {}, "Method", h("select", { name: "method", id: "method" }, ["hed-pf", "pme", "threshold", "template"].map((m) => h("option", { value: m }, m)))),
    h("label", {}, "Particles", h("input", { name: "particles", type: "number", value: 5000, min: 1 })),
    h("label", {}, "Edge model", modelSelect),
    h("label", {}, "Seed", h("input", { name: "seed", type: "number", value: 0, min: 0 })),
    h("label", {}, "Modes to report", h("input", { name: "max_modes", type: "number", value: 4, min: 1 }))),
  h("h3", {}, "Magnified bands"),
  h("table", { style: "width:auto" }, h("thead", {}, h("tr", {}, h("th", {}, "low (Hz)"), h("th", {}, "high (Hz)"), h("th", {}, "α"), h("th"))), bands),
  h("button", { type: "button", onclick: () => addBand() }, "Add band"),
  h("h3", {}, "Reference"), h("label", {}, "Compare with", refKind), beam, refFile,
  h("div", { class: "row", style: "margin-top:.8em" }, submit), formError);
  table.render();
  return h("section", { class: "card", id: "job-setup" },
    h("h2", {}, "ROIs on the first frame"), tools, h("div", { class: "editor" }, canvas), note,
    h("h3", {}, "ROIs"), table.el,
    h("h2", {}, "Job"), form);
}

/** Marks the ROI a refusal names (by `rois[i]` field or by the ROI's quoted name); whether one was. */
function markRefusal(editor, detail, field) {
  let i = -1;
  const m = field && /^rois\[(\d+)\]/.exec(field);
  if (m) i = Number(m[1]);
  else {
    const named = /ROI "([^"]+)"/.exec(detail || "");
    if (named) i = editor.rois.findIndex((r) => r.name === named[1]);
  }
  if (i < 0 || i >= editor.rois.length) return false;
  editor.errors.set(i, detail);
  editor.selected = i;
  return true;
}

// ---------------------------------------------------------------------------- one job

async function jobView(view, id) {
  const opened = routeStarted;
  let job = await call("GET", `/v1/jobs/${id}`);
  const head = h("section", { class: "card", id: "job-status" });
  const results = h("div", { id: "results" });
  view.replaceChildren(head, results);
  let last = null;
  let rate = null;
  const paint = () => {
    const p = job.progress;
    const now = performance.now();
    if (last && p.done > last.done && p.stage === last.stage) {
      const r = (p.done - last.done) / ((now - last.t) / 1000);
      rate = rate === null ? r : 0.7 * rate + 0.3 * r;
    }
    if (!last || p.done !== last.done || p.stage !== last.stage) last = { done: p.done, stage: p.stage, t: now };
    const finished = ["succeeded", "failed", "cancelled"].includes(job.state);
    fill(head,
      h("h1", {}, `Job ${job.id} `, h("span", { class: `state ${job.state}`, id: "job-state" }, job.state)),
      h("div", { class: "progress-line" },
        h("span", {}, "recording ", h("a", { href: `#/recording/${job.recording_id}` }, job.recording_id)),
        h("span", {}, `${job.spec.method || "hed-pf"}, ${job.spec.rois.length} ROIs, edge model ${job.spec.edge_model || "builtin"}`),
        h("span", {}, `attempt ${job.attempts} of ${job.max_attempts}`), h("span", {}, `created ${fmtTime(job.created_at)}`)),
      h("progress", { max: Math.max(1, p.total), value: finished && job.state === "succeeded" ? p.total : p.done }),
      h("div", { class: "progress-line", id: "job-progress" },
        h("span", {}, `stage: ${p.stage}`), h("span", {}, `${p.done} of ${p.total}`),
        h("span", {}, rate ? `${rate.toFixed(1)} frames/s` : ""),
        h("span", {}, rate && !finished ? `time left ${fmtDuration((p.total - p.done) / rate)}` : "")),
      job.error ? h("p", { class: "error", id: "job-failure" }, `${job.error.code}: ${job.error.detail} `,
        job.state === "failed" ? h("a", { href: `#/recording/${job.recording_id}?from=${job.id}` }, "Edit these ROIs") : null) : null,
      h("div", { class: "row" },
        finished ? null : h("button", { class: "danger", id: "cancel", disabled: job.cancel_requested, onclick: async () => {
          try { job = await call("POST", `/v1/jobs/${id}/cancel`); paint(); } catch (e) { banner(e.message); }
        } }, job.cancel_requested ? "Cancelling…" : "Cancel")));
  };
  paint();
  if (!["succeeded", "failed", "cancelled"].includes(job.state)) {
    const abort = new AbortController();
    onLeave(() => abort.abort());
    try {
      await readEvents(`/v1/jobs/${id}/events`, (_, j) => { job = j; paint(); }, abort.signal);
    } catch (e) {
      if (abort.signal.aborted) return;
      // The stream dropped (a restart, a proxy): poll instead.
      while (!["succeeded", "failed", "cancelled"].includes(job.state) && !abort.signal.aborted) {
        await new Promise((ok) => setTimeout(ok, 1000));
        job = await call("GET", `/v1/jobs/${id}`);
        paint();
      }
    }
    job = await call("GET", `/v1/jobs/${id}`);
    paint();
  }
  if (job.state === "succeeded") await showResults(results, job, opened);
}

const PALETTE = ["#1565c0", "#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#ad1457", "#4e342e", "#558b2f", "#283593",
  "#d84315", "#00695c", "#9e9d24", "#5d4037", "#0277bd", "#8e24aa"];

function plotWidth(el) { return Math.max(320, (el.getBoundingClientRect().width || 600) - 4); }

/** A uPlot chart that follows its container's width. */
function chart(el, opts, data) {
  const u = new uPlot({ width: plotWidth(el), height: 300, ...opts }, data, el);
  const ro = new ResizeObserver(() => u.setSize({ width: plotWidth(el), height: 300 }));
  ro.observe(el);
  onLeave(() => { ro.disconnect(); u.destroy(); });
  return u;
}

const bandLabel = (b, spec) => (b === null || b === undefined ? "unmagnified" :
  `band ${b}${spec.bands && spec.bands[b] ? ` (${spec.bands[b].low_hz}–${spec.bands[b].high_hz} Hz, α ${spec.bands[b].alpha})` : ""}`);

async function showResults(root, job, opened) {
  const id = job.id;
  const [disp, spectra, freqs, report] = await Promise.all(["displacements", "spectra", "frequencies", "report"].map((d) => call("GET", `/v1/jobs/${id}/${d}`)));
  const spec = job.spec;
  const rois = spec.rois;
  const bandsHere = [...new Set(disp.series.map((s) => s.band))];
  const mainDir = report.directions.filter((d) => d === "y").length >= report.directions.length / 2 ? "y" : "x";

  // Series: one line per ROI, ± std around the chosen one.
  window.hedpfPlots = {};
  const seriesEl = h("div", { class: "plot", id: "series-plot" });
  const dirSel = h("select", { id: "series-direction" }, ["x", "y"].map((d) => h("option", { value: d, selected: d === mainDir }, d)));
  const bandSel = h("select", { id: "series-band" }, bandsHere.map((b) => h("option", { value: String(b) }, bandLabel(b, spec))));
  const stdSel = h("select", { id: "series-std" }, rois.map((r) => h("option", { value: r.name }, r.name)));
  let seriesPlot = null;
  const drawSeries = () => {
    if (seriesPlot) { seriesPlot.destroy(); seriesEl.replaceChildren(); }
    const band = bandSel.value === "null" ? null : Number(bandSel.value);
    const dir = dirSel.value;
    const list = disp.series.filter((s) => s.band === band);
    const n = list.length ? list[0].dx.length : 0;
    const t = Float64Array.from({ length: n }, (_, i) => i / disp.fps);
    const pick = list.findIndex((s) => s.roi === stdSel.value);
    const values = list.map((s) => (dir === "x" ? s.dx : s.dy));
    const data = [t, ...values];
    const series = [{ label: "t (s)" }, ...list.map((s, i) => ({ label: s.roi, stroke: PALETTE[i % PALETTE.length], width: 1, points: { show: false } }))];
    const bands = [];
    if (pick >= 0) {
      const s = list[pick], v = values[pick], sd = dir === "x" ? s.std_x : s.std_y;
      data.push(v.map((x, i) => x + sd[i]), v.map((x, i) => x - sd[i]));
      const c = PALETTE[pick % PALETTE.length];
      series.push({ label: `${s.roi} +σ`, stroke: c + "55", width: 0.5, points: { show: false } }, { label: `${s.roi} −σ`, stroke: c + "55", width: 0.5, points: { show: false } });
      bands.push({ series: [data.length - 2, data.length - 1], fill: c + "33" });
    }
    seriesPlot = window.hedpfPlots.series = chart(seriesEl, { series, bands, scales: { x: { time: false } }, axes: [{ label: "time (s)" }, { label: `d${dir} (px)` }],
      cursor: { drag: { x: true, y: true, uni: 20 } } }, data);
  };
  for (const s of [dirSel, bandSel, stdSel]) s.addEventListener("change", drawSeries);

  // Spectra: amplitude per ROI, the picked resonances marked.
  const specEl = h("div", { class: "plot", id: "spectra-plot" });
  const specDir = h("select", {}, ["x", "y"].map((d) => h("option", { value: d, selected: d === mainDir }, d)));
  const specBand = h("select", {}, bandsHere.map((b) => h("option", { value: String(b) }, bandLabel(b, spec))));
  let specPlot = null;
  const drawSpectra = () => {
    if (specPlot) { specPlot.destroy(); specEl.replaceChildren(); }
    const band = specBand.value === "null" ? null : Number(specBand.value);
    const chosen = spectra.filter((s) => s.band === band && s.direction === specDir.value);
    if (!chosen.length) { specEl.append(h("p", { class: "muted" }, "No spectrum in this direction.")); return; }
    const f = chosen[0].frequencies_hz;
    const peaks = freqs.peaks.filter((p) => p.band === band);
    // A log axis: amplitudes below 1e-5 of the largest (the window's far leakage) sit on its floor.
    const floor = 1e-5 * Math.max(1e-12, ...chosen.map((s) => s.amplitude.reduce((m, a) => Math.max(m, a), 0)));
    const marks = {
      hooks: { draw: [(u) => {
        const ctx = u.ctx;
        ctx.save();
        ctx.strokeStyle = "#c62828";
        ctx.fillStyle = "#c62828";
        ctx.setLineDash([4, 3]);
        ctx.font = `${11 * devicePixelRatio}px system-ui`;
        for (const p of peaks) {
          const x = u.valToPos(p.frequency_hz, "x", true);
          ctx.beginPath();
          ctx.moveTo(x, u.bbox.top);
          ctx.lineTo(x, u.bbox.top + u.bbox.height);
          ctx.stroke();
          ctx.fillText(`${p.frequency_hz.toFixed(2)} Hz`, x + 3, u.bbox.top + 12 * devicePixelRatio);
        }
        ctx.restore();
      }] },
    };
    specPlot = chart(specEl, {
      plugins: [marks],
      series: [{ label: "f (Hz)" }, ...chosen.map((s, i) => ({ label: s.roi, stroke: PALETTE[i % PALETTE.length], width: 1, points: { show: false } }))],
      scales: { x: { time: false }, y: { distr: 3 } },
      axes: [{ label: "frequency (Hz)" }, { label: "amplitude (px)", size: 60,
        values: (u, splits) => splits.map((v) => (v == null ? "" : v >= 0.01 ? String(+v.toPrecision(2)) : v.toExponential(0))) }],
    }, [f, ...chosen.map((s) => s.amplitude.map((a) => Math.max(a, floor)))]);
  };
  for (const s of [specDir, specBand]) s.addEventListener("change", drawSpectra);

  // The frequency table.
  const freqTable = h("table", { id: "frequency-table" },
    h("thead", {}, h("tr", {}, ["Mode", "Frequency (Hz)", "Amplitude (px)", "Relative", "SNR", "Band", "Supported by"].map((t) => h("th", { class: t === "Mode" || t === "Band" || t === "Supported by" ? "" : "num" }, t)))),
    h("tbody", {}, freqs.peaks.map((p, i) => h("tr", {},
      h("td", {}, i + 1), h("td", { class: "num", dataset: { hz: String(p.frequency_hz) } }, p.frequency_hz.toFixed(3)),
      h("td", { class: "num" }, fmtNum(p.amplitude)), h("td", { class: "num" }, fmtNum(p.relative, 3)), h("td", { class: "num" }, fmtNum(p.snr, 3)),
      h("td", {}, p.band === null ? "—" : p.band), h("td", { class: "muted" }, (p.support || []).length ? `${p.support.length} ROIs` : "—")))));

  // ODS: each mode drawn along the ROIs' positions over the first frame, animated.
  const first = await fetchBitmap(`/v1/recordings/${job.recording_id}/frames/0`);
  const odsCanvas = h("canvas", { class: "ods", id: "ods-canvas" });
  const modeSel = h("select", { id: "ods-mode" }, report.modes.map((m, i) => h("option", { value: i }, `mode ${i + 1}: ${m.frequency_hz.toFixed(2)} Hz`)));
  const gain = h("input", { type: "range", min: 1, max: 100, value: 30 });
  let raf = 0;
  const animate = (t) => {
    const m = report.modes[Number(modeSel.value)];
    const bw = first.bitmap.width, bh = first.bitmap.height;
    const cw = Math.min(1200, plotWidth(odsCanvas.parentElement || odsCanvas));
    const k = cw / bw;
    // (Setting a canvas's size reallocates it: only when the width changed.)
    if (odsCanvas.width !== cw) {
      odsCanvas.width = cw;
      odsCanvas.height = Math.round(bh * k);
    }
    const ctx = odsCanvas.getContext("2d");
    ctx.drawImage(first.bitmap, 0, 0, cw, odsCanvas.height);
    if (m) {
      const peak = Math.max(1e-12, ...m.ods.filter((v) => v !== null).map(Math.abs));
      const amp = (Number(gain.value) / 100) * 0.25 * Math.min(bw, bh) / peak;
      const phase = Math.sin((2 * Math.PI * t) / 1500);
      const pts = rois.map((r, i) => {
        const cx = r.x + r.width / 2, cy = r.y + r.height / 2, v = m.ods[i];
        if (v === null || v === undefined) return null;
        const d = v * amp * phase;
        return report.directions[i] === "x" ? [cx, cy, cx + d, cy] : [cx, cy, cx, cy + d];
      });
      const line = (which, style, dash) => {
        ctx.strokeStyle = style;
        ctx.setLineDash(dash);
        ctx.lineWidth = 2;
        ctx.beginPath();
        let started = false;
        for (const p of pts) {
          if (!p) continue;
          const [x, y] = which ? [p[2], p[3]] : [p[0], p[1]];
          if (started) ctx.lineTo(x * k, y * k); else { ctx.moveTo(x * k, y * k); started = true; }
        }
        ctx.stroke();
      };
      line(false, "#ffffffaa", [4, 4]);
      line(true, "#ff5252", []);
      ctx.fillStyle = "#ff5252";
      for (const p of pts) if (p) { ctx.beginPath(); ctx.arc(p[2] * k, p[3] * k, 3, 0, 2 * Math.PI); ctx.fill(); }
    }
    raf = requestAnimationFrame(animate);
  };
  onLeave(() => cancelAnimationFrame(raf));

  // MAC heat map with its values.
  const mac = report.mac;
  const heat = h("canvas", { class: "heat", id: "mac-heatmap" });
  const drawHeat = () => {
    if (!mac) return;
    const rows = mac.values.length, cols = rows ? mac.values[0].length : 0;
    const cell = 64, left = 150, top = 60;
    heat.width = left + cols * cell + 10;
    heat.height = top + rows * cell + 10;
    const ctx = heat.getContext("2d");
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, heat.width, heat.height);
    ctx.font = "12px system-ui";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    for (let m = 0; m < rows; m++) {
      for (let r = 0; r < cols; r++) {
        const v = mac.values[m][r];
        const s = Math.round(255 * (1 - v));
        ctx.fillStyle = `rgb(${s},${Math.round(110 + 145 * (1 - v))},255)`;
        ctx.fillRect(left + r * cell, top + m * cell, cell - 2, cell - 2);
        ctx.fillStyle = v > 0.55 ? "#fff" : "#1c2430";
        ctx.fillText(v.toFixed(3), left + r * cell + cell / 2, top + m * cell + cell / 2);
      }
      ctx.fillStyle = "#1c2430";
      ctx.textAlign = "right";
      ctx.fillText(`mode ${m + 1} (${report.modes[m] ? report.modes[m].frequency_hz.toFixed(1) : "?"} Hz)`, left - 8, top + m * cell + cell / 2);
      ctx.textAlign = "center";
    }
    for (let r = 0; r < cols; r++) {
      const ref = mac.reference[r] || {};
      ctx.fillStyle = "#1c2430";
      ctx.fillText(`ref ${r + 1}`, left + r * cell + cell / 2, top - 28);
      if (ref.frequency_hz) ctx.fillText(`${ref.frequency_hz.toFixed(1)} Hz`, left + r * cell + cell / 2, top - 12);
    }
  };

  const trac = report.trac;
  const tracTable = trac ? h("table", { id: "trac-table" },
    h("thead", {}, h("tr", {}, ["ROI", "Band", "Direction", "TRAC", "MSE (px²)"].map((t) => h("th", {}, t)))),
    h("tbody", {}, trac.map((e) => h("tr", {}, h("td", {}, e.roi), h("td", {}, e.band === null ? "—" : e.band), h("td", {}, e.direction),
      h("td", { class: "num" }, e.trac.toFixed(4)), h("td", { class: "num" }, fmtNum(e.mse, 3))))))
    : h("p", { class: "muted" }, "No reference series given: TRAC and MSE need one (or compare with another job below).");

  // Magnified strips, one per band for a chosen ROI.
  const strips = h("div", { class: "strip", id: "magnified" });
  if (spec.bands && spec.bands.length) {
    const roiSel = h("select", {}, rois.map((r) => h("option", { value: r.name }, r.name)));
    const load = async () => {
      const imgs = await Promise.all(spec.bands.map(async (b, k) => {
        try {
          const s = await fetchBitmap(`/v1/jobs/${id}/magnified?band=${k}&roi=${encodeURIComponent(roiSel.value)}`);
          return h("figure", {}, h("img", { src: s.url, alt: `band ${k}` }), h("figcaption", { class: "muted" },
            `${bandLabel(k, spec)}; frames ${s.headers.get("X-Frames") || ""}; originals above, magnified below`));
        } catch (e) { return h("p", { class: "muted" }, `${bandLabel(k, spec)}: ${e.message}`); }
      }));
      strips.replaceChildren(h("label", {}, "ROI", roiSel), ...imgs);
    };
    roiSel.addEventListener("change", load);
    load();
  }

  // Comparison with another succeeded job on the same recording.
  const others = await call("GET", `/v1/jobs?recording_id=${job.recording_id}&state=succeeded&limit=100`);
  const otherSel = h("select", {}, others.items.filter((j) => j.id !== id).map((j) => h("option", { value: j.id }, `${j.spec.method || "hed-pf"} · ${j.id}`)));

  const docs = ["displacements", "spectra", "frequencies", "report"];
  const exportsList = ["series.csv", "spectra.csv", "frequencies.csv", "shapes.csv", "mac.csv", "trac.csv", "results.uff", "bundle.zip"];
  const downloads = h("div", { class: "downloads", id: "downloads" },
    docs.map((d) => h("button", { onclick: () => download(`/v1/jobs/${id}/${d}`, `${d}.json`).catch((e) => banner(e.message)) }, `${d}.json`)),
    exportsList.map((n) => h("button", { onclick: () => download(`/v1/jobs/${id}/exports/${n}`, n).catch((e) => banner(e.message)) }, n)));

  fill(root,
    h("section", { class: "card" }, h("h2", {}, "Resonances"), freqTable,
      h("p", { class: "legend-note" }, `Resolution ${fmtNum(freqs.resolution_hz, 3)} Hz (bins of ${fmtNum(freqs.bin_hz, 3)} Hz, ${freqs.window} window)`,
        (report.left_out || []).length ? `; left out: ${report.left_out.map((l) => l.roi || JSON.stringify(l)).join(", ")}` : "")),
    h("div", { class: "grid2" },
      h("section", { class: "card" }, h("h2", {}, "Displacements"),
        h("div", { class: "row" }, h("label", {}, "Direction", dirSel), h("label", {}, "Series", bandSel), h("label", {}, "± σ of", stdSel)),
        seriesEl, h("p", { class: "legend-note" }, "Drag to zoom, double-click to reset.")),
      h("section", { class: "card" }, h("h2", {}, "Spectra"),
        h("div", { class: "row" }, h("label", {}, "Direction", specDir), h("label", {}, "Series", specBand)), specEl)),
    h("div", { class: "grid2" },
      h("section", { class: "card" }, h("h2", {}, "Operational deflection shapes"),
        h("div", { class: "row" }, h("label", {}, "Mode", modeSel), h("label", {}, "Exaggeration", gain)), odsCanvas,
        h("p", { class: "legend-note" }, `Dashed: the ROIs' centres at rest; red: the shape (${report.ods_method}), exaggerated, over one cycle.`)),
      h("section", { class: "card" }, h("h2", {}, "MAC"), mac ? heat : h("p", { class: "muted" }, "No reference shapes given: MAC needs a reference (a cantilever beam or mode shapes)."))),
    h("section", { class: "card" }, h("h2", {}, "TRAC and MSE per ROI"), tracTable),
    spec.bands && spec.bands.length ? h("section", { class: "card" }, h("h2", {}, "Magnified previews"), strips) : null,
    h("section", { class: "card" }, h("h2", {}, "Compare with another job"),
      otherSel.options.length ? h("div", { class: "row" }, otherSel, h("button", { onclick: () => (location.hash = `#/compare/${id}/${otherSel.value}`) }, "Compare"))
        : h("p", { class: "muted" }, "No other succeeded job on this recording.")),
    h("section", { class: "card" }, h("h2", {}, "Downloads"), downloads));
  drawSeries();
  drawSpectra();
  drawHeat();
  raf = requestAnimationFrame(animate);
  // For the page's own timing (and its browser test): opening to plots drawn.
  // (uPlot draws on the next frame: the time is taken after it.)
  await new Promise((ok) => requestAnimationFrame(() => setTimeout(ok, 0)));
  const now = performance.now();
  root.dataset.drawnMs = (now - opened).toFixed(0);
  window.hedpfTimings = { job: id, results_drawn_ms: now - opened, since_navigation_ms: now,
    series: disp.series.length, frames: disp.series.length ? disp.series[0].dx.length : 0 };
}

// ---------------------------------------------------------------------------- comparison

async function compareView(view, a, b) {
  const cmp = await call("POST", "/v1/comparisons", { json: { job_a: a, job_b: b } });
  const [da, db] = await Promise.all([a, b].map((j) => call("GET", `/v1/jobs/${j}/displacements`)));
  const sel = h("select", {}, cmp.entries.map((e, i) => h("option", { value: i }, `${e.roi} ${e.direction}${e.band === null ? "" : ` band ${e.band}`}`)));
  const el = h("div", { class: "plot", id: "compare-plot" });
  let u = null;
  const draw = () => {
    if (u) { u.destroy(); el.replaceChildren(); }
    const e = cmp.entries[Number(sel.value)];
    if (!e) return;
    const pick = (d) => d.series.find((s) => s.roi === e.roi && s.band === e.band);
    const sa = pick(da), sb = pick(db);
    const va = e.direction === "x" ? sa.dx : sa.dy, vb = e.direction === "x" ? sb.dx : sb.dy;
    const mean = (v) => v.reduce((s, x) => s + x, 0) / v.length;
    const ma = mean(va), mb = mean(vb);
    const t = va.map((_, i) => i / da.fps);
    u = chart(el, { series: [{ label: "t (s)" }, { label: `${cmp.method_a} (A)`, stroke: PALETTE[0] }, { label: `${cmp.method_b} (B)`, stroke: PALETTE[1] }],
      scales: { x: { time: false } }, axes: [{ label: "time (s)" }, { label: "mean-removed (px)" }] },
    [t, va.map((x) => x - ma), vb.map((x) => x - mb)]);
  };
  sel.addEventListener("change", draw);
  view.replaceChildren(
    h("h1", {}, "Comparison"),
    h("section", { class: "card" },
      h("p", {}, "A: ", h("a", { href: `#/job/${a}` }, `${cmp.method_a} · ${a}`), " — B: ", h("a", { href: `#/job/${b}` }, `${cmp.method_b} · ${b}`)),
      h("table", { id: "comparison-table" },
        h("thead", {}, h("tr", {}, ["ROI", "Band", "Direction", "TRAC", "MSE (px²)"].map((t) => h("th", {}, t)))),
        h("tbody", {}, cmp.entries.map((e) => h("tr", {}, h("td", {}, e.roi), h("td", {}, e.band === null ? "—" : e.band), h("td", {}, e.direction),
          h("td", { class: "num" }, e.trac.toFixed(4)), h("td", { class: "num" }, fmtNum(e.mse, 3))))))),
    h("section", { class: "card" }, h("h2", {}, "Series, A over B"), h("label", {}, "Series", sel), el));
  draw();
}

// ---------------------------------------------------------------------------- start

showKeyState();
route();
