// semal-plugin's labelling page: the HTTP API is described in semal_plugin/labelling/server.py.
// Labels: -2 not labelled yet, -1 void / skip, 0..C-1 class index. Region map: -1 outside the step.
"use strict";

const NOT_LABELLED = -2, VOID = -1;
const OUTLINE = "rgb(255, 0, 255)"; // semal_plugin.tools.export.HIGHLIGHT: no class has it
const $ = (id) => document.getElementById(id);
const canvas = $("canvas"), ctx = canvas.getContext("2d");
const off = document.createElement("canvas"), octx = off.getContext("2d");

let S = null;                  // /api/state
let W = 0, H = 0, scale = 1;
let pos = 0;                   // index into S.frames
let F = null;                  // the current frame: {frame, name, regions, labels, img, outline}
let value = 0;                 // the class a click gives (-1 = void / skip)
let brushMode = false, painting = null, hover = -1;
let pendingDigit = null, digitTime = 0;
const undoStack = [];
let queue = Promise.resolve();

function decode(b64, Type) {
  const bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

async function api(path, body) {
  const init = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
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

function classColour(v) {
  return v >= 0 ? S.classes[v].colour : [40, 40, 40];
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
}

function buildPalette() {
  const ol = $("palette");
  ol.innerHTML = "";
  const items = [{ index: VOID, name: "void / skip", colour: [40, 40, 40], key: "0 x" }]
    .concat(S.classes.map((c) => ({ ...c, key: String(c.index + 1) })));
  for (const c of items) {
    const li = document.createElement("li");
    li.dataset.value = c.index;
    li.innerHTML = `<span class="key"></span><span class="swatch"></span><span class="name"></span>`;
    li.querySelector(".key").textContent = c.key;
    li.querySelector(".swatch").style.background = `rgb(${c.colour.join(",")})`;
    li.querySelector(".name").textContent = c.name;
    li.addEventListener("click", () => choose(c.index));
    ol.appendChild(li);
  }
  choose(value);
}

function choose(v) {
  value = v;
  for (const li of $("palette").children) li.classList.toggle("active", Number(li.dataset.value) === v);
}

function buildFrames() {
  const ol = $("frames");
  ol.innerHTML = "";
  S.frames.forEach((f, i) => {
    const li = document.createElement("li");
    li.dataset.frame = f.frame;
    li.dataset.name = f.name;
    li.addEventListener("click", () => show(i));
    ol.appendChild(li);
  });
}

function fitScale() {
  const room = Math.max(200, window.innerWidth - 340), tall = Math.max(150, window.innerHeight - 120);
  scale = Math.max(1, Math.min(room / W, tall / H));
  canvas.width = Math.round(W * scale);
  canvas.height = Math.round(H * scale);
  canvas.dataset.scale = scale;
  if (F) F.outline = outline(F.regions);
}

function outline(regions) {
  const p = new Path2D(), s = scale;
  for (let y = 0; y < H; y++) {
    for (let x = 0; x < W; x++) {
      const r = regions[y * W + x];
      const right = x + 1 < W ? regions[y * W + x + 1] : -1;
      const below = y + 1 < H ? regions[(y + 1) * W + x] : -1;
      if (r !== right && (r >= 0 || right >= 0)) { p.moveTo((x + 1) * s, y * s); p.lineTo((x + 1) * s, (y + 1) * s); }
      if (r !== below && (r >= 0 || below >= 0)) { p.moveTo(x * s, (y + 1) * s); p.lineTo((x + 1) * s, (y + 1) * s); }
      if (r >= 0 && x === 0) { p.moveTo(0, y * s); p.lineTo(0, (y + 1) * s); }
      if (r >= 0 && y === 0) { p.moveTo(x * s, 0); p.lineTo((x + 1) * s, 0); }
    }
  }
  return p;
}

function draw() {
  if (!F || !F.img.complete) return;
  ctx.imageSmoothingEnabled = true;
  ctx.drawImage(F.img, 0, 0, canvas.width, canvas.height);
  const od = octx.createImageData(W, H), d = od.data;
  const paintColour = classColour(value);
  for (let i = 0; i < W * H; i++) {
    const r = F.regions[i], l = F.labels[i], o = 4 * i;
    let c = null, a = 0;
    if (r < 0) { c = [0, 0, 0]; a = 150; }
    else if (painting && painting.has(i)) { c = paintColour; a = 210; }
    else if (l >= 0) { c = S.classes[l].colour; a = 140; }
    else if (l === VOID) { c = [40, 40, 40]; a = 190; }
    else if (r === hover) { c = [255, 255, 255]; a = 60; }
    if (c) { d[o] = c[0]; d[o + 1] = c[1]; d[o + 2] = c[2]; d[o + 3] = a; }
  }
  off.width = W; off.height = H;
  octx.putImageData(od, 0, 0);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(off, 0, 0, canvas.width, canvas.height);
  ctx.strokeStyle = OUTLINE;
  ctx.lineWidth = Math.max(1, Math.min(2, scale / 3));
  ctx.stroke(F.outline);
}

async function show(i) {
  pos = (i + S.frames.length) % S.frames.length;
  const t = S.frames[pos].frame;
  const j = await api(`/api/frame/${t}`);
  const img = new Image();
  const loaded = new Promise((ok, bad) => { img.onload = ok; img.onerror = () => bad(new Error("the frame image did not load")); });
  img.src = `/api/frame/${t}/image.png`;
  await loaded;
  const regions = decode(j.regions, Int32Array);
  F = { frame: t, name: j.name, regions, labels: decode(j.labels, Int16Array), img, outline: outline(regions) };
  history.replaceState(null, "", `#frame=${t}`);
  $("where").textContent = `step ${S.step} \u00b7 frame ${pos + 1} of ${S.frames.length} (${j.name})`;
  updateCounts(S.counts);
  draw();
}

function answer(j) {
  if (j.edit) undoStack.push(j.edit);
  updateCounts(j.counts);
  if (F && j.frame === F.frame) {
    F.labels = decode(j.labels, Int16Array);
    draw();
  }
}

function pixelAt(ev) {
  const rect = canvas.getBoundingClientRect();
  const x = Math.floor((ev.clientX - rect.left) / (rect.width / W)), y = Math.floor((ev.clientY - rect.top) / (rect.height / H));
  return x >= 0 && y >= 0 && x < W && y < H ? y * W + x : -1;
}

function brushAt(p) {
  const rad = Number($("brush").value), x0 = p % W, y0 = Math.floor(p / W);
  for (let y = Math.max(0, y0 - rad); y <= Math.min(H - 1, y0 + rad); y++)
    for (let x = Math.max(0, x0 - rad); x <= Math.min(W - 1, x0 + rad); x++)
      if ((x - x0) ** 2 + (y - y0) ** 2 <= rad * rad + rad && F.regions[y * W + x] >= 0) painting.add(y * W + x);
}

canvas.addEventListener("mousedown", (ev) => {
  const p = pixelAt(ev);
  if (!F || p < 0) return;
  if (brushMode) { painting = new Set(); brushAt(p); draw(); return; }
  const region = F.regions[p];
  if (region < 0) { showError(new Error("that pixel belongs to no region of this step")); return; }
  const frame = F.frame, v = value;
  enqueue(async () => answer(await api("/api/label", { frame, region, value: v })));
});

canvas.addEventListener("mousemove", (ev) => {
  const p = pixelAt(ev);
  if (!F) return;
  if (painting && p >= 0) { brushAt(p); draw(); return; }
  const r = p >= 0 ? F.regions[p] : -1;
  if (r !== hover) { hover = r; draw(); }
});

window.addEventListener("mouseup", () => {
  if (!painting) return;
  const pixels = Array.from(painting), frame = F.frame, v = value;
  painting = null;
  if (!pixels.length) { draw(); return; }
  enqueue(async () => answer(await api("/api/label", { frame, pixels, value: v })));
});

function undo() {
  const edit = undoStack.pop();
  if (!edit) { showError(new Error("nothing to undo")); return; }
  enqueue(async () => {
    const j = await api("/api/undo", { edit });
    const i = S.frames.findIndex((f) => f.frame === j.frame);
    if (!F || j.frame !== F.frame) await show(i);
    answer({ ...j, edit: null });
  });
}

function setMode(brush) {
  brushMode = brush;
  $("mode").textContent = brush ? "mode: brush" : "mode: click";
}

function nextOpen() {
  for (let k = 1; k <= S.frames.length; k++) {
    const i = (pos + k) % S.frames.length, c = S.counts.frames[S.frames[i].frame];
    if (c.labelled < c.total) return enqueue(() => show(i));
  }
  showError(new Error("every region of this step is labelled"));
}

window.addEventListener("keydown", (ev) => {
  if (ev.target instanceof HTMLInputElement) return;
  const k = ev.key;
  if ((ev.ctrlKey || ev.metaKey) && k.toLowerCase() === "z") { ev.preventDefault(); undo(); return; }
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (/^[0-9]$/.test(k)) {
    const d = Number(k), now = performance.now();
    if (pendingDigit !== null && now - digitTime < 700 && pendingDigit * 10 + d <= S.classes.length) {
      choose(pendingDigit * 10 + d - 1);
      pendingDigit = null;
    } else if (d === 0) { choose(VOID); pendingDigit = null; }
    else if (d <= S.classes.length) { choose(d - 1); pendingDigit = d; digitTime = now; }
    return;
  }
  const actions = {
    x: () => choose(VOID), b: () => setMode(!brushMode), z: undo, u: undo,
    n: () => enqueue(() => show(pos + 1)), ArrowRight: () => enqueue(() => show(pos + 1)),
    p: () => enqueue(() => show(pos - 1)), ArrowLeft: () => enqueue(() => show(pos - 1)),
    " ": nextOpen,
    "[": () => { $("brush").value = Number($("brush").value) - 1; },
    "]": () => { $("brush").value = Number($("brush").value) + 1; },
  };
  if (actions[k]) { ev.preventDefault(); actions[k](); }
});

$("prev").addEventListener("click", () => enqueue(() => show(pos - 1)));
$("next").addEventListener("click", () => enqueue(() => show(pos + 1)));
$("next-open").addEventListener("click", nextOpen);
$("undo").addEventListener("click", undo);
$("mode").addEventListener("click", () => setMode(!brushMode));
window.addEventListener("resize", () => { fitScale(); draw(); });
// Another tab may have labelled meanwhile: coming back to this one shows the saved state.
window.addEventListener("focus", () => enqueue(async () => {
  S.counts = (await api("/api/state")).counts;
  if (F) await show(pos);
}));

async function start() {
  S = await api("/api/state");
  W = S.width; H = S.height;
  buildPalette();
  buildFrames();
  fitScale();
  const m = /frame=(\d+)/.exec(location.hash);
  const i = m ? S.frames.findIndex((f) => f.frame === Number(m[1])) : 0;
  await show(Math.max(0, i));
  document.body.dataset.ready = "1";
}

enqueue(start);
