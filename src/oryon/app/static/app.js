// The demo page: read the form (files as base64), POST /api/estimate, show masks, matches, pose, 3D view.
"use strict";

const $ = (id) => document.getElementById(id);
const SIDES = ["anchor", "query"];
for (const side of SIDES) {  // the same fields for both views, from one template
  const fs = $(side);
  fs.appendChild($("view-fields").content.cloneNode(true));
  const img = fs.querySelector(".preview");
  img.id = `${side}-preview`; img.src = `/example/${side}_rgb.png`;
}
const viewer = new CloudViewer($("viewer"));
let layers = {};

function readFile(input) {
  const file = input.files && input.files[0];
  if (!file) return Promise.resolve(null);
  return new Promise((resolve, reject) => {
    const reader = new FileReader();
    reader.onload = () => resolve({name: file.name, data: reader.result.split(",", 2)[1] || ""});
    reader.onerror = () => reject(new Error(`cannot read ${file.name}`));
    reader.readAsDataURL(file);
  });
}

async function readView(side) {
  const fs = $(side), out = {depth_scale: fs.querySelector("[name=depth_scale]").value};
  for (const kind of ["rgb", "depth", "intrinsics"]) out[kind] = await readFile(fs.querySelector(`[name=${kind}]`));
  return out;
}

let profiles = {};

async function loadDefaults() {
  const d = await (await fetch("/api/defaults")).json();
  $("profile").replaceChildren(...Object.keys(d.profiles).map((name) => new Option(name)));
  $("prompt").value = d.prompt; $("model").value = d.model; $("profile").value = d.profile;
  $("mask_threshold").value = d.mask_threshold; $("solver").value = d.solver;
  profiles = d.profiles;
}

// a profile's own threshold and solver, so that the form does not override them unseen
function showProfile() {
  const p = profiles[$("profile").value];
  if (p) { $("mask_threshold").value = p.mask_threshold; $("solver").value = p.solver; }
}

function showError(message) {
  $("error").textContent = message; $("error").hidden = false;
}

function showPose(res) {
  const table = $("pose-matrix");
  table.innerHTML = "";
  if (res.pose) {
    for (const row of res.pose) {
      const tr = table.insertRow();
      for (const v of row) tr.insertCell().textContent = v;
    }
  }
  $("pose-summary").textContent = res.ok ? res.summary : `No pose: ${res.reason}`;
  $("pose-timings").textContent = "server " + res.seconds.toFixed(2) + " s: " +
    Object.entries(res.timings).map(([k, v]) => `${k} ${v.toFixed(2)} s`).join(", ");
  const blob = new Blob([JSON.stringify(res.pose_json, null, 1)], {type: "application/json"});
  const link = $("download");
  if (link.href.startsWith("blob:")) URL.revokeObjectURL(link.href);
  link.href = URL.createObjectURL(blob);
}

function showClouds(clouds) {
  const F = Float32Array;
  layers = {
    scene: {points: decodeArray(clouds.scene, F), colors: decodeArray(clouds.scene_rgb, Uint8Array), visible: $("show-scene").checked, size: 2},
    object_q: {points: decodeArray(clouds.object_q, F), colors: null, color: [255, 200, 0], visible: true, size: 2, bias: 8},
  };
  if (clouds.object_a) layers.object_a = {points: decodeArray(clouds.object_a, F), colors: null, color: [0, 200, 255], visible: true, size: 2, bias: 8};
  const focus = layers.object_q.points.length ? layers.object_q.points : layers.scene.points;
  viewer.setLayers([layers.scene, layers.object_q, layers.object_a].filter(Boolean), focus);
}

async function run(event) {
  if (event) event.preventDefault();
  $("error").hidden = true;
  $("run").disabled = true;
  $("status").textContent = "Estimating...";
  const t0 = performance.now();
  try {
    const payload = {
      prompt: $("prompt").value, model: $("model").value, profile: $("profile").value,
      mask_threshold: $("mask_threshold").value,
      solver: $("solver").value, overrides: $("overrides").value,
      anchor: await readView("anchor"), query: await readView("query"),
    };
    const resp = await fetch("/api/estimate", {method: "POST", headers: {"Content-Type": "application/json"},
                                                body: JSON.stringify(payload)});
    let res;
    try { res = await resp.json(); } catch (e) { throw new Error(`the server answered ${resp.status} without a result`); }
    if (!resp.ok || res.error) throw new Error(res.error || `the server answered ${resp.status}`);
    showPose(res);
    $("img-masks").src = res.images.masks;
    $("img-matches").src = res.images.matches;
    $("pose-figure").hidden = !res.images.pose;
    if (res.images.pose) $("img-pose").src = res.images.pose;
    $("results").hidden = false;
    showClouds(res.clouds);
    $("status").textContent = `Done in ${((performance.now() - t0) / 1000).toFixed(2)} s (${res.settings}).`;
    $("status").dataset.state = "done";
  } catch (e) {
    showError(e.message || String(e));
    $("status").textContent = "";
    $("status").dataset.state = "error";
  } finally {
    $("run").disabled = false;
  }
}

function previewOnChange(side) {
  $(side).querySelector("[name=rgb]").addEventListener("change", (e) => {
    const file = e.target.files[0];
    $(`${side}-preview`).src = file ? URL.createObjectURL(file) : `/example/${side}_rgb.png`;
  });
}

$("form").addEventListener("submit", run);
$("profile").addEventListener("change", showProfile);
$("back-to-example").addEventListener("click", () => {
  $("form").reset(); $("overrides").value = "";
  for (const input of document.querySelectorAll("input[type=file]")) input.value = "";
  for (const side of SIDES) $(`${side}-preview`).src = `/example/${side}_rgb.png`;
  loadDefaults();
});
$("show-scene").addEventListener("change", (e) => { if (layers.scene) { layers.scene.visible = e.target.checked; viewer.draw(); } });
SIDES.forEach(previewOnChange);
loadDefaults().then(() => { document.body.dataset.ready = "1"; });
