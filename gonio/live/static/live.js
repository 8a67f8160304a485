// goniorig live page: polls /api/state, reloads the frame when a new one is published, sends
// moves and camera settings as JSON POSTs with the token in the X-Gonio-Token header.
"use strict";
const token = new URLSearchParams(window.location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
let shownSeq = 0;
let loading = false;

function fmt(x, digits) {
  return (x === null || x === undefined || !Number.isFinite(x)) ? "–" : x.toFixed(digits);
}
function pct(x) { return fmt(100 * x, 3) + " %"; }

async function post(path, body) {
  const r = await fetch(path, {
    method: "POST",
    headers: { "Content-Type": "application/json", "X-Gonio-Token": token },
    body: JSON.stringify(body),
  });
  const data = await r.json();
  $("error").textContent = r.ok ? "" : (data.error || ("HTTP " + r.status));
  return data;
}

function drawHistogram(hist) {
  const c = $("histogram"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (!hist || !hist.counts) return;
  const counts = hist.counts, top = Math.log10(1 + Math.max(...counts));
  const w = c.width / counts.length;
  g.fillStyle = "#335";
  counts.forEach((n, i) => {
    const h = top > 0 ? c.height * Math.log10(1 + n) / top : 0;
    g.fillRect(i * w, c.height - h, Math.max(w - 1, 1), h);
  });
  g.fillStyle = "#c22";
  g.fillRect(c.width - w, 0, 1, c.height);
}

function show(s) {
  if (s.radiance) {
    $("angle").textContent = fmt(s.angle_deg, 2);
    $("moving").textContent = s.moving ? "(moving)" : "";
    $("target").textContent = s.target_deg === null ? "none" : fmt(s.target_deg, 2);
    $("limits").textContent = s.limits_deg ? s.limits_deg.map((v) => fmt(v, 1)).join(" .. ") : "–";
    $("exposure").textContent = String(s.exposure_s);
    $("gain").textContent = String(s.gain);
    $("format").textContent = s.pixel_format + " " + s.width + "x" + s.height;
    $("saturated").textContent = pct(s.saturated_fraction);
    $("sat-limit").textContent = pct(s.saturation_limit);
    $("sat-badge").classList.toggle("bad", s.radiance.saturated_fraction > s.saturation_limit);
    $("black").textContent = pct(s.black_fraction);
    $("black-level").textContent = fmt(s.black_level, 1);
    $("codes").textContent = fmt(s.min_code, 0) + " .. " + fmt(s.max_code, 0) + " of " + fmt(s.white_level, 0);
    $("black-badge").classList.toggle("bad", s.radiance.black_fraction > s.black_limit);
    drawHistogram(s.histogram);
    const w = s.window;
    $("window").textContent = w.source + ", " + w.pixels + " px, bbox [" + w.bbox.join(", ") + "]" +
      (w.note ? " (" + w.note + ")" : "");
    $("radiance").textContent = fmt(s.radiance.mean, 4) + " ± " + fmt(s.radiance.stderr, 4);
    $("radiance-unit").textContent = s.radiance.unit;
    $("radiance-reason").textContent = s.radiance.valid ? "" : "not usable: " + s.radiance.reason;
    $("backends").textContent = "stage " + s.backends.stage + ", camera " + s.backends.camera;
    $("fps").textContent = fmt(s.frame.fps, 1) + " frames/s";
  }
  $("rig-error").textContent = s.error ? "rig: " + s.error : "";
  const seq = s.frame ? s.frame.seq : 0;
  if (seq > shownSeq && !loading) {
    loading = true;
    const img = $("frame");
    img.onload = () => { shownSeq = seq; img.dataset.seq = String(seq); loading = false; };
    img.onerror = () => { loading = false; };
    img.src = "/api/frame.png?token=" + encodeURIComponent(token) + "&seq=" + seq;
  }
}

async function poll() {
  try {
    const r = await fetch("/api/state", { headers: { "X-Gonio-Token": token } });
    if (r.ok) show(await r.json());
    else $("rig-error").textContent = "state: HTTP " + r.status;
  } catch (e) {
    $("rig-error").textContent = "no connection to gonio live";
  }
  setTimeout(poll, 150);
}

$("go").addEventListener("click", () => post("/api/move", { angle_deg: parseFloat($("goto").value) }));
$("step-plus").addEventListener("click", () => post("/api/move", { step_deg: parseFloat($("step").value) }));
$("step-minus").addEventListener("click", () => post("/api/move", { step_deg: -parseFloat($("step").value) }));
$("apply").addEventListener("click", () => {
  const body = {};
  const e = parseFloat($("exposure-in").value), g = parseFloat($("gain-in").value);
  if (Number.isFinite(e)) body.exposure_s = e;
  if (Number.isFinite(g)) body.gain = g;
  post("/api/camera", body);
});
poll();
