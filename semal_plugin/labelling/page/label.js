// semal-plugin's labelling page: the HTTP API is described in semal_plugin/labelling/server.py,
// what the page shows and its keys in docs/labelling.md#the-labelling-page.
// Labels: -2 not labelled yet, -1 void / skip, 0..C-1 class index. Region map: -1 outside the step.
// Coordinates: labels and regions are at the run's working size W x H ("image pixels"); the frame's
// RGB comes at the scene's own size and is drawn over the same W x H extent. The view shows the
// image at `scale` CSS pixels per image pixel times `zoom`, centred on image point (cx, cy).
"use strict";

const NOT_LABELLED = -2, VOID = -1;
const OUTLINE = "rgb(255, 0, 255)"; // semal_plugin.tools.export.HIGHLIGHT: no class has it
const VOID_COLOUR = [40, 40, 40];
const DIM_ALPHA = 48;          // outside the step's regions: a light veil, the context stays readable
const PENDING_MS = 1000;       // how long a first digit waits for a second (classes 10 and above)
const POLL_MS = 1000;          // a labelled step asks this often whether `run --resume` made the next
const MAX_LEVEL = 8;           // zoom = 2^(level / 2): 1x (the whole frame) .. 16x
const UNDO_MAX = 500;          // changes kept for undo per run and step
const TOKEN = document.querySelector("meta[name='semal-token']").content; // writes carry it (server.py)
const $ = (id) => document.getElementById(id);
const canvas = $("canvas"), ctx = canvas.getContext("2d");
const off = document.createElement("canvas"), octx = off.getContext("2d");

let S = null;                  // /api/state
let W = 0, H = 0, scale = 1;   // working size; CSS pixels per image pixel at zoom 1
let level = 0, zoom = 1, cx = 0, cy = 0; // the view: zoom over `scale`, its centre in image pixels
let pos = 0;                   // index into S.frames
let F = null;                  // the current frame: {frame, name, regions, labels, img, open, outline, found, dirty}
let value = 0;                 // the class a click gives (-1 = void / skip)
let brushMode = false, hover = -1;
let dim = true, showLabels = true; // veil outside the step (d); fills and outlines (h)
let painting = null, last = null; // a brush stroke: the pixels so far, the last point (image coordinates)
let panning = null;            // {x, y}: a drag that moves the view (middle button, or with space held)
let spaceDown = false, spaceUsed = false;
let pending = null;            // {digits, timer}: a first digit that a second may extend (10 and above)
let flash = null;              // {x, y, r, start}: the region "find" points at
let pollTimer = null;
let undoStack = [];            // edit ids, newest last; kept per run and step in localStorage
let queue = Promise.resolve();

function decode(b64, Type) {
  const bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

async function api(path, body) {
  const init = body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json", "X-Semal-Token": TOKEN }, body: JSON.stringify(body),
  };
  const r = await fetch(path, init);
  const j = await r.json();
  if (!r.ok) throw new Error(j.error || r.statusText);
  return j;
}

// Requests run one after another, so an older answer never overwrites a newer one.
function enqueue(job) {
  queue = queue.then(job).catch(showError);
  return queue;
}

let errorTimer = null;
function showError(e) {
  $("error").textContent = e.message || String(e);
  clearTimeout(errorTimer);
  errorTimer = setTimeout(() => { $("error").textContent = ""; }, 8000);
}

const rgb = (c) => `rgb(${c.join(",")})`;
const classColour = (v) => (v >= 0 ? S.classes[v].colour : VOID_COLOUR);
const className = (v) => (v >= 0 ? `${v + 1} ${S.classes[v].name}` : "void / skip");

// the chosen class and brush radius, per run, in this browser
const storeKey = () => `semal-plugin:label:${S.run}`;
function saveChoice() {
  try { localStorage.setItem(storeKey(), JSON.stringify({ value, radius: radius() })); } catch (e) { /* storage off: nothing kept */ }
}
function loadChoice() {
  try { return JSON.parse(localStorage.getItem(storeKey()) || "null"); } catch (e) { return null; }
}

function updateCounts(counts) {
  S.counts = counts;
  $("counter").textContent = `${counts.labelled} of ${counts.total} regions labelled`;
  for (const li of $("frames").children) {
    const c = counts.frames[li.dataset.frame];
    li.textContent = `${li.dataset.name} ${c.labelled}/${c.total}`;
    li.classList.toggle("done", c.labelled === c.total);
    li.classList.toggle("current", Number(li.dataset.frame) === S.frames[pos].frame);
  }
  showDone(counts.labelled === counts.total);
}

// A labelled step says what comes next, offers to run it here, and (following the run) waits
// for the next step: the page opens it by itself.
function showDone(done) {
  const box = $("done");
  box.hidden = !done;
  if (done && box.dataset.step !== String(S.step)) {
    box.dataset.step = S.step;
    const lastRound = S.step >= S.rounds - 1;
    const newest = S.step === S.steps[S.steps.length - 1];
    const then = lastRound
      ? `It trains round ${S.step}, the run's last, and the run is finished (add --rounds ${S.rounds + 1} to go on).`
      : `It trains round ${S.step} on these labels and chooses the regions of step ${S.step + 1}; ` +
        (S.following ? "this page then shows them by itself." : "serve them with semal-plugin label --run (without --round).");
    box.innerHTML = `<b>Every region of labelling step ${S.step} is labelled.</b> Next, in a terminal: <code></code> <span class="then"></span>` +
      (S.following && newest ? ` Or here: <button id="next-round"></button> <span id="round-state" aria-live="polite"></span>` : "");
    box.querySelector("code").textContent = S.resume;
    box.querySelector(".then").textContent = then;
    const button = $("next-round");
    if (button) {
      button.textContent = lastRound ? `train round ${S.step} (the last)` : `train round ${S.step} and choose step ${S.step + 1}`;
      button.addEventListener("click", () => enqueue(async () => {
        button.disabled = true;
        showRound((await api("/api/next-round", { step: S.step })).round);
      }));
    }
  }
  if (done && S.round) showRound(S.round);
  if (done && S.following && !pollTimer) {
    pollTimer = setInterval(() => enqueue(async () => {
      const st = await api("/api/state");
      if (st.step !== S.step) { await start(); return; }
      S.round = st.round;
      showRound(st.round);
    }), POLL_MS);
  } else if (!(done && S.following) && pollTimer) {
    clearInterval(pollTimer);
    pollTimer = null;
  }
}

// the background round's phase, or how it ended
function showRound(r) {
  const el = $("round-state"), button = $("next-round");
  if (!el || !r || r.step !== S.step) return;  // a round of an earlier step says nothing here
  if (r.running) el.textContent = `${r.phase}\u2026`;
  else if (r.error) el.textContent = r.error;
  else if (r.finished) el.textContent = "done: the run has finished its rounds (metrics.json)";
  else el.textContent = "";
  if (button) button.disabled = r.running || r.finished;
  document.body.dataset.round = r.running ? "running" : r.error ? "error" : r.finished ? "finished" : "";
}

function buildPalette() {
  const ol = $("palette");
  ol.innerHTML = "";
  const items = [{ index: VOID, name: "void / skip", colour: VOID_COLOUR, key: "0 x" }]
    .concat(S.classes.map((c) => ({ ...c, key: String(c.index + 1) })));
  for (const c of items) {
    const li = document.createElement("li");
    li.dataset.value = c.index;
    li.dataset.find = `${c.key} ${c.name}`.toLowerCase();
    li.title = c.name;
    li.innerHTML = `<span class="key"></span><span class="swatch"></span><span class="name"></span>`;
    li.querySelector(".key").textContent = c.key;
    li.querySelector(".swatch").style.background = rgb(c.colour);
    li.querySelector(".name").textContent = c.name;
    li.addEventListener("click", () => choose(c.index));
    ol.appendChild(li);
  }
}

function choose(v) {
  value = v;
  for (const li of $("palette").children) li.classList.toggle("active", Number(li.dataset.value) === v);
  renderChosen();
  saveChoice();
}

// The chosen class, beside the cursor and in the header, with a pending first digit.
function renderChosen() {
  for (const el of [$("chosen"), $("tag")]) {
    el.querySelector(".swatch").style.background = rgb(classColour(value));
    el.querySelector(".name").textContent = className(value);
    el.querySelector(".pending").textContent = pending ? `${pending.digits}_ ?` : "";
  }
}

function endPending() {
  if (!pending) return;
  clearTimeout(pending.timer);
  pending = null;
  renderChosen();
}

// A digit chooses its class at once; where a second digit can still name a class (10 and
// above), it waits PENDING_MS for one, shown as "1_ ?". A click, Esc or the wait ends it, and
// the click then gives the class already chosen: `1` click `2` click gives classes 1 and 2.
function digit(d) {
  const C = S.classes.length;
  if (pending) {
    const n = Number(pending.digits + d);
    endPending();
    if (n <= C) { choose(n - 1); return; }
  }
  if (d === 0) { choose(VOID); return; }
  if (d > C) { showError(new Error(`there is no class ${d}: this run has ${C} classes`)); return; }
  choose(d - 1);
  if (d * 10 <= C) {
    pending = { digits: String(d), timer: setTimeout(endPending, PENDING_MS) };
    renderChosen();
  }
}

function applyFilter() {
  const q = $("filter").value.trim().toLowerCase();
  for (const li of $("palette").children) li.hidden = q !== "" && !li.dataset.find.includes(q);
}

function clearFilter() {
  $("filter").value = "";
  applyFilter();
  $("filter").blur();
}

function buildFrames() {
  const ol = $("frames");
  ol.innerHTML = "";
  S.frames.forEach((f, i) => {
    const li = document.createElement("li");
    li.dataset.frame = f.frame;
    li.dataset.name = f.name;
    li.addEventListener("click", () => enqueue(() => show(i)));
    ol.appendChild(li);
  });
}

// ---- the view: fit, zoom about a point, pan --------------------------------------------------

function fitScale() {
  const stage = $("stage"), dpr = window.devicePixelRatio || 1;
  scale = Math.max(0.05, Math.min(stage.clientWidth / W, stage.clientHeight / H));
  canvas.style.width = `${W * scale}px`;
  canvas.style.height = `${H * scale}px`;
  canvas.width = Math.max(1, Math.round(W * scale * dpr));
  canvas.height = Math.max(1, Math.round(H * scale * dpr));
  canvas.dataset.scale = scale;
}

// the image point at the view's top-left corner
const originX = () => cx - W / (2 * zoom), originY = () => cy - H / (2 * zoom);

// Zoom 1 shows the whole frame; zoomed in, the view's centre stays on the image (so "find" can
// centre a region at the border).
function setView(l, x, y) {
  level = Math.min(MAX_LEVEL, Math.max(0, l));
  zoom = 2 ** (level / 2);
  if (level === 0) { cx = W / 2; cy = H / 2; }
  else { cx = Math.min(W, Math.max(0, x)); cy = Math.min(H, Math.max(0, y)); }
  canvas.dataset.zoom = zoom;
  $("zoom-fit").textContent = `${zoom < 10 ? zoom.toFixed(1) : Math.round(zoom)}x`;
  canvas.classList.toggle("zoomed", level > 0);
  draw();
  placeCursor();
}

// Zoom by `dl` levels (2 levels = 2x) keeping the image point under CSS point (px, py) of the
// canvas where it is; without a point, about the view's centre.
function zoomAt(dl, px, py) {
  if (px === undefined) { px = W * scale / 2; py = H * scale / 2; }
  const k0 = scale * zoom, ix = originX() + px / k0, iy = originY() + py / k0;
  const l = Math.min(MAX_LEVEL, Math.max(0, level + dl)), z = 2 ** (l / 2), k = scale * z;
  setView(l, ix - px / k + W / (2 * z), iy - py / k + H / (2 * z));
}

function zoomKey(dl) {
  if (cursorPt) zoomAt(dl, (cursorPt.x - originX()) * scale * zoom, (cursorPt.y - originY()) * scale * zoom);
  else zoomAt(dl);
}

function panBy(dx, dy) {  // CSS pixels: the image moves with the drag
  if (level === 0) return;
  const k = scale * zoom;
  setView(level, cx - dx / k, cy - dy / k);
}

const resetView = () => setView(0, W / 2, H / 2);

// ---- drawing -------------------------------------------------------------------------------

// Regions of the step with a pixel not labelled yet: these are outlined, the others filled.
function openRegions(regions, labels) {
  const open = new Set();
  for (let i = 0; i < W * H; i++) if (regions[i] >= 0 && labels[i] === NOT_LABELLED) open.add(regions[i]);
  return open;
}

// the outlines of the open regions, in image pixels (drawn under the view's transform)
function outline(regions, open) {
  const p = new Path2D();
  const isOpen = (r) => r >= 0 && open.has(r);
  for (let y = 0; y < H; y++) {
    for (let x = 0; x < W; x++) {
      const r = regions[y * W + x];
      const right = x + 1 < W ? regions[y * W + x + 1] : -1;
      const below = y + 1 < H ? regions[(y + 1) * W + x] : -1;
      if (r !== right && (isOpen(r) || isOpen(right))) { p.moveTo(x + 1, y); p.lineTo(x + 1, y + 1); }
      if (r !== below && (isOpen(r) || isOpen(below))) { p.moveTo(x, y + 1); p.lineTo(x + 1, y + 1); }
      if (isOpen(r) && x === 0) { p.moveTo(0, y); p.lineTo(0, y + 1); }
      if (isOpen(r) && y === 0) { p.moveTo(x, 0); p.lineTo(x + 1, 0); }
    }
  }
  return p;
}

function setLabels(labels) {
  F.labels = labels;
  F.open = openRegions(F.regions, labels);
  F.outline = outline(F.regions, F.open);
  F.dirty = true;
}

// what lies over the image, one RGBA pixel per image pixel (scaled up by nearest neighbour)
function renderOverlay() {
  const od = octx.createImageData(W, H), d = od.data;
  const paintColour = classColour(value);
  for (let i = 0; i < W * H; i++) {
    const r = F.regions[i], l = F.labels[i], o = 4 * i;
    let c = null, a = 0;
    if (painting && painting.has(i)) { c = paintColour; a = 220; }
    else if (!showLabels) continue;
    else if (r < 0) { if (dim) { c = [0, 0, 0]; a = DIM_ALPHA; } }
    else if (l >= 0) { c = S.classes[l].colour; a = 160; }
    else if (l === VOID) { c = VOID_COLOUR; a = 200; }
    else if (r === hover) { c = [255, 255, 255]; a = 60; }
    if (c) { d[o] = c[0]; d[o + 1] = c[1]; d[o + 2] = c[2]; d[o + 3] = a; }
  }
  off.width = W; off.height = H;
  octx.putImageData(od, 0, 0);
  F.dirty = false;
}

function redraw() {  // after a change of what the overlay shows
  if (F) F.dirty = true;
  draw();
}

function draw() {
  if (!F || !F.img.complete) return;
  const sx = canvas.width / W * zoom, sy = canvas.height / H * zoom;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#111";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.setTransform(sx, 0, 0, sy, -originX() * sx, -originY() * sy);
  // the scene's own pixels: smoothed while small, crisp once one covers 4 device pixels or more
  ctx.imageSmoothingEnabled = sx * W / F.img.naturalWidth < 4;
  ctx.imageSmoothingQuality = "high";
  ctx.drawImage(F.img, 0, 0, W, H);
  if (F.dirty) renderOverlay();
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(off, 0, 0, W, H);
  if (showLabels) {
    ctx.strokeStyle = OUTLINE;
    ctx.lineWidth = Math.max(1, Math.min(2, sx / 3)) / sx;
    ctx.stroke(F.outline);
  }
  drawFlash(sx);
  ctx.setTransform(1, 0, 0, 1, 0, 0);
}

// "find": rings that close in on the region, so a region of a few pixels is seen at once.
function drawFlash(sx) {
  if (!flash) return;
  const t = (performance.now() - flash.start) / 1200;
  if (t >= 1) { flash = null; return; }
  const inner = flash.r + 6 / sx;
  const rad = inner + (1 - Math.min(1, t * 1.6)) * Math.max(W, H) / (3 * zoom);
  for (const [colour, width] of [["#000", 5], ["#fff", 2]]) {
    ctx.beginPath();
    ctx.arc(flash.x, flash.y, rad, 0, 2 * Math.PI);
    ctx.strokeStyle = colour;
    ctx.lineWidth = width / sx;
    ctx.stroke();
  }
  requestAnimationFrame(draw);
}

// A new frame opens whole (zoom 1); the same frame, reloaded, keeps the view.
async function show(i) {
  pos = (i + S.frames.length) % S.frames.length;
  const t = S.frames[pos].frame;
  const j = await api(`/api/frame/${t}`);
  const img = new Image();
  const loaded = new Promise((ok, bad) => { img.onload = ok; img.onerror = () => bad(new Error("the frame image did not load")); });
  img.src = `/api/frame/${t}/image.png`;
  await loaded;
  const same = F && F.frame === t;
  F = { frame: t, name: j.name, regions: decode(j.regions, Int32Array), img, found: same ? F.found : null };
  setLabels(decode(j.labels, Int16Array));
  history.replaceState(null, "", `#frame=${t}`);
  $("where").textContent = `step ${S.step} \u00b7 frame ${pos + 1} of ${S.frames.length} (${j.name})`;
  updateCounts(S.counts);
  if (same) draw(); else resetView();
}

// ---- undo, kept per run and step in this browser -------------------------------------------

const undoKey = () => `semal-plugin:undo:${S.run}:${S.step}`;
function storedUndo() {
  try {
    const a = JSON.parse(localStorage.getItem(undoKey()) || "[]");
    return Array.isArray(a) ? a.filter((e) => typeof e === "string") : [];
  } catch (e) { return undoStack.slice(); }  // storage off: this tab's own list
}
function keepUndo(stack) {
  undoStack = stack.slice(-UNDO_MAX);
  try { localStorage.setItem(undoKey(), JSON.stringify(undoStack)); } catch (e) { /* storage off */ }
  $("undo").textContent = undoStack.length ? `undo (${undoStack.length})` : "undo";
}
// Read, change, write: another tab of this browser on the same step adds to the same list.
const pushUndo = (edit) => keepUndo(storedUndo().concat([edit]));
function forgetOtherSteps() {
  const prefix = `semal-plugin:undo:${S.run}:`;
  try {
    for (let i = localStorage.length - 1; i >= 0; i--) {
      const key = localStorage.key(i);
      if (key.startsWith(prefix) && key !== undoKey()) localStorage.removeItem(key);
    }
  } catch (e) { /* storage off */ }
}

function answer(j) {
  if (j.edit) pushUndo(j.edit);
  updateCounts(j.counts);
  if (F && j.frame === F.frame) {
    setLabels(decode(j.labels, Int16Array));
    draw();
  }
}

// ---- the cursor: the chosen class beside it, the brush's size around it, what is under it ---

function imagePoint(ev) {
  const rect = canvas.getBoundingClientRect();
  return { x: originX() + (ev.clientX - rect.left) / rect.width * W / zoom, y: originY() + (ev.clientY - rect.top) / rect.height * H / zoom };
}

function pixelOf(pt) {
  const x = Math.floor(pt.x), y = Math.floor(pt.y);
  return x >= 0 && y >= 0 && x < W && y < H ? y * W + x : -1;
}

const radius = () => Number($("brush").value);
function setRadius(r) {
  $("brush").value = r;  // the range clamps it
  $("brush-size").textContent = radius();
  saveChoice();
}

let cursorPt = null;
function placeCursor() {
  const tag = $("tag"), ring = $("ring");
  tag.hidden = !cursorPt;
  ring.hidden = !(cursorPt && brushMode);
  if (!cursorPt) return;
  const k = scale * zoom, cw = W * scale, ch = H * scale;
  const px = (cursorPt.x - originX()) * k, py = (cursorPt.y - originY()) * k;
  tag.style.left = `${Math.max(0, Math.min(px + 18, cw - tag.offsetWidth))}px`;
  tag.style.top = `${py + 18 + tag.offsetHeight > ch ? Math.max(0, py - 18 - tag.offsetHeight) : py + 18}px`;
  const p = pixelOf(cursorPt);
  let here = "";
  if (p >= 0 && F) {
    const l = F.labels[p];
    here = F.regions[p] < 0 ? "here: not in this step" : l === NOT_LABELLED ? "here: not labelled" : `here: ${className(l)}`;
  }
  tag.querySelector(".here").textContent = here;
  if (brushMode) {
    // the brush covers the pixels within sqrt(r^2 + r) of the one under the cursor (brushAt)
    const size = (2 * radius() + 1) * k;
    const rx = (Math.floor(cursorPt.x) + 0.5 - originX()) * k, ry = (Math.floor(cursorPt.y) + 0.5 - originY()) * k;
    Object.assign(ring.style, { width: `${size}px`, height: `${size}px`, left: `${rx - size / 2}px`, top: `${ry - size / 2}px` });
  }
}

function brushAt(x0, y0) {
  const rad = radius();
  for (let y = Math.max(0, y0 - rad); y <= Math.min(H - 1, y0 + rad); y++)
    for (let x = Math.max(0, x0 - rad); x <= Math.min(W - 1, x0 + rad); x++)
      if ((x - x0) ** 2 + (y - y0) ** 2 <= rad * rad + rad && F.regions[y * W + x] >= 0) painting.add(y * W + x);
}

// Mousemove events land far apart on a fast drag: stamp the brush every quarter pixel along
// the segment from the last point, so the stroke has no gaps.
function strokeTo(pt) {
  const dx = pt.x - last.x, dy = pt.y - last.y, n = Math.max(1, Math.ceil(4 * Math.hypot(dx, dy)));
  for (let k = 1; k <= n; k++) brushAt(Math.floor(last.x + dx * k / n), Math.floor(last.y + dy * k / n));
  last = pt;
}

canvas.addEventListener("mousedown", (ev) => {
  if (ev.button === 1 || (ev.button === 0 && spaceDown)) {  // a drag that moves the view
    ev.preventDefault();
    panning = { x: ev.clientX, y: ev.clientY };
    spaceUsed = true;
    canvas.classList.add("panning");
    return;
  }
  if (ev.button !== 0) return;
  endPending();  // a click ends a pending digit and gives the class already chosen
  const pt = imagePoint(ev), p = pixelOf(pt);
  if (!F || p < 0) return;
  if (brushMode) {
    painting = new Set();
    last = pt;
    brushAt(Math.floor(pt.x), Math.floor(pt.y));
    redraw();
    return;
  }
  const region = F.regions[p];
  if (region < 0) { showError(new Error("that pixel belongs to no region of this step")); return; }
  const frame = F.frame, v = value, step = S.step;
  enqueue(async () => answer(await api("/api/label", { frame, region, value: v, step })));
});

window.addEventListener("mousemove", (ev) => {
  if (!panning) return;
  panBy(ev.clientX - panning.x, ev.clientY - panning.y);
  panning = { x: ev.clientX, y: ev.clientY };
});

canvas.addEventListener("mousemove", (ev) => {
  if (!F) return;
  const pt = imagePoint(ev), p = pixelOf(pt);
  cursorPt = pt;
  placeCursor();
  if (painting) { strokeTo(pt); redraw(); return; }
  const r = p >= 0 ? F.regions[p] : -1;
  if (r !== hover) { hover = r; redraw(); }
});

canvas.addEventListener("mouseleave", () => {
  cursorPt = null;
  placeCursor();
  if (hover !== -1) { hover = -1; redraw(); }
});

// the wheel zooms about the cursor (100 units, one notch of most mice, = 2^(1/2))
canvas.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  const unit = ev.deltaMode === 1 ? 33 : ev.deltaMode === 2 ? 400 : 1;
  const rect = canvas.getBoundingClientRect();
  zoomAt(-ev.deltaY * unit / 100, ev.clientX - rect.left, ev.clientY - rect.top);
}, { passive: false });

window.addEventListener("mouseup", () => {
  if (panning) { panning = null; canvas.classList.remove("panning"); return; }
  if (!painting) return;
  const pixels = Array.from(painting), frame = F.frame, v = value, step = S.step;
  painting = null;
  last = null;
  if (!pixels.length) { redraw(); return; }
  enqueue(async () => answer(await api("/api/label", { frame, pixels, value: v, step })));
});

function undo() {
  const stack = storedUndo(), edit = stack.pop();
  if (!edit) { showError(new Error("nothing to undo (undo covers this browser's changes to this step since the server started)")); return; }
  keepUndo(stack);
  enqueue(async () => {
    const j = await api("/api/undo", { edit, step: S.step });
    const i = S.frames.findIndex((f) => f.frame === j.frame);
    if (!F || j.frame !== F.frame) await show(i);
    answer({ ...j, edit: null });
  });
}

function setMode(brush) {
  brushMode = brush;
  $("mode").textContent = brush ? "mode: brush" : "mode: click";
  placeCursor();
}

function setDim(on) {
  dim = on;
  $("dim").setAttribute("aria-pressed", String(on));
  redraw();
}

function setShowLabels(on) {
  showLabels = on;
  $("labels").setAttribute("aria-pressed", String(on));
  redraw();
}

function nextOpenFrame() {
  for (let k = 1; k <= S.frames.length; k++) {
    const i = (pos + k) % S.frames.length, c = S.counts.frames[S.frames[i].frame];
    if (c.labelled < c.total) return i;
  }
  return -1;
}

function nextOpen() {
  const i = nextOpenFrame();
  if (i < 0) showError(new Error("every region of this step is labelled"));
  else enqueue(() => show(i));
}

// The next unlabelled region in reading order (this frame's, then the next frame's with
// regions left): flashed, and centred in the view when zoomed in. The point is the region's
// pixel nearest its centroid, so it lies inside the region even where the region is not convex.
function findHere() {
  const order = [], seen = new Set();
  for (let i = 0; i < W * H; i++) {
    const r = F.regions[i];
    if (r >= 0 && F.open.has(r) && !seen.has(r)) { seen.add(r); order.push(r); }
  }
  if (!order.length) return false;
  const r = order[(order.indexOf(F.found) + 1) % order.length];
  let n = 0, sx = 0, sy = 0;
  for (let i = 0; i < W * H; i++) if (F.regions[i] === r) { n++; sx += i % W; sy += Math.floor(i / W); }
  const mx = sx / n, my = sy / n;
  let best = -1, bestD = Infinity;
  for (let i = 0; i < W * H; i++) {
    if (F.regions[i] !== r) continue;
    const d = (i % W - mx) ** 2 + (Math.floor(i / W) - my) ** 2;
    if (d < bestD) { bestD = d; best = i; }
  }
  F.found = r;
  flash = { x: best % W + 0.5, y: Math.floor(best / W) + 0.5, r: Math.sqrt(n / Math.PI), start: performance.now() };
  canvas.dataset.found = r;
  if (level > 0) setView(level, flash.x, flash.y);
  else draw();
  return true;
}

function findNext() {
  if (!F) return;
  if (findHere()) return;
  const i = nextOpenFrame();
  if (i < 0) { showError(new Error("every region of this step is labelled")); return; }
  const l = level;  // the next frame opens at the zoom "find" was asked at
  enqueue(async () => { await show(i); setView(l, W / 2, H / 2); findHere(); });
}

function isTyping(target) {
  return target instanceof HTMLTextAreaElement || (target instanceof HTMLInputElement && target.type === "text");
}

// Arrows move the view while zoomed in; at the whole frame left / right turn frames.
function arrow(dx, dy, frameStep) {
  if (level > 0) panBy(-dx * W * scale / 4, -dy * H * scale / 4);
  else if (frameStep) enqueue(() => show(pos + frameStep));
}

window.addEventListener("keydown", (ev) => {
  if (isTyping(ev.target) || !S) return;  // the class filter has its own keys
  const k = ev.key;
  if ((ev.ctrlKey || ev.metaKey) && k.toLowerCase() === "z") { ev.preventDefault(); undo(); return; }
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (/^[0-9]$/.test(k)) { ev.preventDefault(); digit(Number(k)); return; }
  if (k === "Enter" && pending) { ev.preventDefault(); endPending(); return; }
  if (k === " ") {  // held: a drag moves the view; tapped: the next frame with regions left (on release)
    ev.preventDefault();
    if (document.activeElement instanceof HTMLElement && document.activeElement !== document.body) document.activeElement.blur();
    if (!ev.repeat && !spaceDown) { spaceDown = true; spaceUsed = false; canvas.classList.add("grab"); }
    return;
  }
  const actions = {
    x: () => { endPending(); choose(VOID); }, b: () => setMode(!brushMode), z: undo, u: undo, f: findNext,
    Escape: endPending, "/": () => $("filter").focus(),
    n: () => enqueue(() => show(pos + 1)), p: () => enqueue(() => show(pos - 1)),
    ArrowRight: () => arrow(1, 0, 1), ArrowLeft: () => arrow(-1, 0, -1), ArrowUp: () => arrow(0, -1, 0), ArrowDown: () => arrow(0, 1, 0),
    "+": () => zoomKey(2), "=": () => zoomKey(2), "-": () => zoomKey(-2), r: resetView,
    d: () => setDim(!dim), h: () => setShowLabels(!showLabels),
    "[": () => { setRadius(radius() - 1); placeCursor(); },
    "]": () => { setRadius(radius() + 1); placeCursor(); },
  };
  if (actions[k]) {
    ev.preventDefault();
    // keys act on the page, not on a focused button or the brush slider
    if (document.activeElement instanceof HTMLElement && document.activeElement !== document.body) document.activeElement.blur();
    actions[k]();
  }
});

window.addEventListener("keyup", (ev) => {
  if (ev.key !== " " || !spaceDown) return;
  spaceDown = false;
  canvas.classList.remove("grab");
  if (!spaceUsed && !isTyping(ev.target)) nextOpen();
});

$("filter").addEventListener("input", applyFilter);
$("filter").addEventListener("keydown", (ev) => {
  if (ev.key === "Enter") {
    ev.preventDefault();
    const li = Array.from($("palette").children).find((el) => !el.hidden);
    if (li) choose(Number(li.dataset.value));
    clearFilter();
  } else if (ev.key === "Escape") {
    clearFilter();
  }
});
// The slider gives the keys back as soon as it is let go (b, digits, [ ] work at once).
$("brush").addEventListener("input", () => { $("brush-size").textContent = radius(); placeCursor(); });
$("brush").addEventListener("change", () => { saveChoice(); $("brush").blur(); });
$("brush").addEventListener("pointerup", () => $("brush").blur());
$("prev").addEventListener("click", () => enqueue(() => show(pos - 1)));
$("next").addEventListener("click", () => enqueue(() => show(pos + 1)));
$("next-open").addEventListener("click", nextOpen);
$("find").addEventListener("click", findNext);
$("undo").addEventListener("click", undo);
$("mode").addEventListener("click", () => setMode(!brushMode));
$("zoom-in").addEventListener("click", () => zoomAt(2));
$("zoom-out").addEventListener("click", () => zoomAt(-2));
$("zoom-fit").addEventListener("click", resetView);
$("dim").addEventListener("click", () => setDim(!dim));
$("labels").addEventListener("click", () => setShowLabels(!showLabels));
// the canvas takes the room the layout leaves it (the header wraps, the done box comes and goes)
new ResizeObserver(() => { if (S) { fitScale(); draw(); placeCursor(); } }).observe($("stage"));
// Another tab may have labelled meanwhile, or `run --resume` made the next step: coming back
// to this tab shows what is saved.
window.addEventListener("focus", () => enqueue(async () => {
  if (!S) return;
  const st = await api("/api/state");
  if (st.step !== S.step) { await start(); return; }
  S.counts = st.counts;
  if (F) await show(pos);
}));

async function start() {
  const before = S ? S.step : null;
  S = await api("/api/state");
  W = S.width; H = S.height;
  if (before !== null && before !== S.step) $("done").dataset.step = "";
  forgetOtherSteps();  // the changes of other steps cannot be undone any more
  // and those an earlier start of the server made: it no longer knows them
  keepUndo(storedUndo().filter((e) => e.startsWith(`${S.edits}-`)));
  buildPalette();
  buildFrames();
  applyFilter();
  const saved = loadChoice();
  if (saved && Number.isInteger(saved.radius)) setRadius(saved.radius);
  choose(saved && Number.isInteger(saved.value) && saved.value >= VOID && saved.value < S.classes.length ? saved.value : value);
  fitScale();
  const m = /frame=(\d+)/.exec(location.hash);
  const i = m ? S.frames.findIndex((f) => f.frame === Number(m[1])) : 0;
  await show(Math.max(0, i));
  document.body.dataset.ready = "1";
  document.body.dataset.step = S.step;
}

enqueue(start);
