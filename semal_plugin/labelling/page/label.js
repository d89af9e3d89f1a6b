// semal-plugin's labelling page: the HTTP API is described in semal_plugin/labelling/server.py,
// what the page shows and its keys in docs/labelling.md#the-labelling-page.
// Labels: -2 not labelled yet, -1 void / skip, 0..C-1 class index. Region map: -1 outside the step.
"use strict";

const NOT_LABELLED = -2, VOID = -1;
const OUTLINE = "rgb(255, 0, 255)"; // semal_plugin.tools.export.HIGHLIGHT: no class has it
const VOID_COLOUR = [40, 40, 40];
const PENDING_MS = 1000;       // how long a first digit waits for a second (classes 10 and above)
const POLL_MS = 1000;          // a labelled step asks this often whether `run --resume` made the next
const TOKEN = document.querySelector("meta[name='semal-token']").content; // writes carry it (server.py)
const $ = (id) => document.getElementById(id);
const canvas = $("canvas"), ctx = canvas.getContext("2d");
const off = document.createElement("canvas"), octx = off.getContext("2d");

let S = null;                  // /api/state
let W = 0, H = 0, scale = 1;
let pos = 0;                   // index into S.frames
let F = null;                  // the current frame: {frame, name, regions, labels, img, open, outline, found}
let value = 0;                 // the class a click gives (-1 = void / skip)
let brushMode = false, hover = -1;
let painting = null, last = null; // a brush stroke: the pixels so far, the last point (image coordinates)
let pending = null;            // {digits, timer}: a first digit that a second may extend (10 and above)
let flash = null;              // {x, y, r, start}: the region "find" points at
let pollTimer = null;
const undoStack = [];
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

function fitScale() {
  const top = canvas.getBoundingClientRect().top + window.scrollY;
  const room = Math.max(200, window.innerWidth - 340), tall = Math.max(150, window.innerHeight - top - 32);
  scale = Math.max(1, Math.min(room / W, tall / H));
  canvas.width = Math.round(W * scale);
  canvas.height = Math.round(H * scale);
  canvas.dataset.scale = scale;
  if (F) F.outline = outline(F.regions, F.open);
}

// Regions of the step with a pixel not labelled yet: these are outlined, the others filled.
function openRegions(regions, labels) {
  const open = new Set();
  for (let i = 0; i < W * H; i++) if (regions[i] >= 0 && labels[i] === NOT_LABELLED) open.add(regions[i]);
  return open;
}

function outline(regions, open) {
  const p = new Path2D(), s = scale;
  const isOpen = (r) => r >= 0 && open.has(r);
  for (let y = 0; y < H; y++) {
    for (let x = 0; x < W; x++) {
      const r = regions[y * W + x];
      const right = x + 1 < W ? regions[y * W + x + 1] : -1;
      const below = y + 1 < H ? regions[(y + 1) * W + x] : -1;
      if (r !== right && (isOpen(r) || isOpen(right))) { p.moveTo((x + 1) * s, y * s); p.lineTo((x + 1) * s, (y + 1) * s); }
      if (r !== below && (isOpen(r) || isOpen(below))) { p.moveTo(x * s, (y + 1) * s); p.lineTo((x + 1) * s, (y + 1) * s); }
      if (isOpen(r) && x === 0) { p.moveTo(0, y * s); p.lineTo(0, (y + 1) * s); }
      if (isOpen(r) && y === 0) { p.moveTo(x * s, 0); p.lineTo((x + 1) * s, 0); }
    }
  }
  return p;
}

function setLabels(labels) {
  F.labels = labels;
  F.open = openRegions(F.regions, labels);
  F.outline = outline(F.regions, F.open);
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
    if (r < 0) { c = [0, 0, 0]; a = 80; }  // outside the step: dimmed, still recognisable
    else if (painting && painting.has(i)) { c = paintColour; a = 220; }
    else if (l >= 0) { c = S.classes[l].colour; a = 160; }
    else if (l === VOID) { c = VOID_COLOUR; a = 200; }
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
  drawFlash();
}

// "find": rings that close in on the region, so a region of a few pixels is seen at once.
function drawFlash() {
  if (!flash) return;
  const t = (performance.now() - flash.start) / 1200;
  if (t >= 1) { flash = null; return; }
  const x = flash.x * scale, y = flash.y * scale, inner = flash.r * scale + 6;
  const rad = inner + (1 - Math.min(1, t * 1.6)) * Math.max(canvas.width, canvas.height) / 3;
  for (const [colour, width] of [["#000", 5], ["#fff", 2]]) {
    ctx.beginPath();
    ctx.arc(x, y, rad, 0, 2 * Math.PI);
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.stroke();
  }
  requestAnimationFrame(draw);
}

async function show(i) {
  pos = (i + S.frames.length) % S.frames.length;
  const t = S.frames[pos].frame;
  const j = await api(`/api/frame/${t}`);
  const img = new Image();
  const loaded = new Promise((ok, bad) => { img.onload = ok; img.onerror = () => bad(new Error("the frame image did not load")); });
  img.src = `/api/frame/${t}/image.png`;
  await loaded;
  F = { frame: t, name: j.name, regions: decode(j.regions, Int32Array), img, found: null };
  setLabels(decode(j.labels, Int16Array));
  history.replaceState(null, "", `#frame=${t}`);
  $("where").textContent = `step ${S.step} \u00b7 frame ${pos + 1} of ${S.frames.length} (${j.name})`;
  updateCounts(S.counts);
  draw();
}

function answer(j) {
  if (j.edit) undoStack.push(j.edit);
  updateCounts(j.counts);
  if (F && j.frame === F.frame) {
    setLabels(decode(j.labels, Int16Array));
    draw();
  }
}

// cursor: the chosen class beside it, the brush's size around it, what is under it
function imagePoint(ev) {
  const rect = canvas.getBoundingClientRect();
  return { x: (ev.clientX - rect.left) * W / rect.width, y: (ev.clientY - rect.top) * H / rect.height };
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
  const cx = cursorPt.x * scale, cy = cursorPt.y * scale;
  tag.style.left = `${Math.min(cx + 18, canvas.width - tag.offsetWidth)}px`;
  tag.style.top = `${cy + 18 + tag.offsetHeight > canvas.height ? cy - 18 - tag.offsetHeight : cy + 18}px`;
  const p = pixelOf(cursorPt);
  let here = "";
  if (p >= 0 && F) {
    const l = F.labels[p];
    here = F.regions[p] < 0 ? "here: not in this step" : l === NOT_LABELLED ? "here: not labelled" : `here: ${className(l)}`;
  }
  tag.querySelector(".here").textContent = here;
  if (brushMode) {
    // the brush covers the pixels within sqrt(r^2 + r) of the one under the cursor (brushAt)
    const size = (2 * radius() + 1) * scale;
    const px = (Math.floor(cursorPt.x) + 0.5) * scale, py = (Math.floor(cursorPt.y) + 0.5) * scale;
    Object.assign(ring.style, { width: `${size}px`, height: `${size}px`, left: `${px - size / 2}px`, top: `${py - size / 2}px` });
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
  if (ev.button !== 0) return;
  endPending();  // a click ends a pending digit and gives the class already chosen
  const pt = imagePoint(ev), p = pixelOf(pt);
  if (!F || p < 0) return;
  if (brushMode) {
    painting = new Set();
    last = pt;
    brushAt(Math.floor(pt.x), Math.floor(pt.y));
    draw();
    return;
  }
  const region = F.regions[p];
  if (region < 0) { showError(new Error("that pixel belongs to no region of this step")); return; }
  const frame = F.frame, v = value, step = S.step;
  enqueue(async () => answer(await api("/api/label", { frame, region, value: v, step })));
});

canvas.addEventListener("mousemove", (ev) => {
  if (!F) return;
  const pt = imagePoint(ev), p = pixelOf(pt);
  cursorPt = pt;
  placeCursor();
  if (painting) { strokeTo(pt); draw(); return; }
  const r = p >= 0 ? F.regions[p] : -1;
  if (r !== hover) { hover = r; draw(); }
});

canvas.addEventListener("mouseleave", () => {
  cursorPt = null;
  placeCursor();
  if (hover !== -1) { hover = -1; draw(); }
});

window.addEventListener("mouseup", () => {
  if (!painting) return;
  const pixels = Array.from(painting), frame = F.frame, v = value, step = S.step;
  painting = null;
  last = null;
  if (!pixels.length) { draw(); return; }
  enqueue(async () => answer(await api("/api/label", { frame, pixels, value: v, step })));
});

function undo() {
  const edit = undoStack.pop();
  if (!edit) { showError(new Error("nothing to undo (undo covers this tab's changes since the page loaded)")); return; }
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
// regions left): brought into view and flashed.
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
  F.found = r;
  flash = { x: sx / n + 0.5, y: sy / n + 0.5, r: Math.sqrt(n / Math.PI), start: performance.now() };
  canvas.dataset.found = r;
  const top = canvas.getBoundingClientRect().top + flash.y * scale;
  if (top < 0 || top > window.innerHeight) window.scrollBy({ top: top - window.innerHeight / 2 });
  draw();
  return true;
}

function findNext() {
  if (!F) return;
  if (findHere()) return;
  const i = nextOpenFrame();
  if (i < 0) { showError(new Error("every region of this step is labelled")); return; }
  enqueue(async () => { await show(i); findHere(); });
}

function isTyping(target) {
  return target instanceof HTMLTextAreaElement || (target instanceof HTMLInputElement && target.type === "text");
}

window.addEventListener("keydown", (ev) => {
  if (isTyping(ev.target) || !S) return;  // the class filter has its own keys
  const k = ev.key;
  if ((ev.ctrlKey || ev.metaKey) && k.toLowerCase() === "z") { ev.preventDefault(); undo(); return; }
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (/^[0-9]$/.test(k)) { ev.preventDefault(); digit(Number(k)); return; }
  if (k === "Enter" && pending) { ev.preventDefault(); endPending(); return; }
  const actions = {
    x: () => { endPending(); choose(VOID); }, b: () => setMode(!brushMode), z: undo, u: undo, f: findNext,
    Escape: endPending, "/": () => $("filter").focus(),
    n: () => enqueue(() => show(pos + 1)), ArrowRight: () => enqueue(() => show(pos + 1)),
    p: () => enqueue(() => show(pos - 1)), ArrowLeft: () => enqueue(() => show(pos - 1)),
    " ": nextOpen,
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
window.addEventListener("resize", () => { fitScale(); draw(); });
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
  if (before !== null && before !== S.step) {
    undoStack.length = 0;  // edits of the old step are gone
    $("done").dataset.step = "";
  }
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
