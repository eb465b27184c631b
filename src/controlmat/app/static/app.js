// controlmat web app: upload, mask brush, progress (server-sent events), maps, three.js preview, history.
const $ = (id) => document.getElementById(id);
const state = { task: "capture", job: null, result: 0, source: null, map: "render", maskKey: null, painted: false,
                before: null, adopt: null };

// ------------------------------------------------------------------ form
function setTask(task) {
  state.task = task;
  for (const b of document.querySelectorAll(".tab")) b.classList.toggle("active", b.dataset.task === task);
  $("prompt-row").hidden = task !== "generate";
  $("submit").textContent = task === "capture" ? "Capture" : "Generate";
  $("drop-text").textContent = task === "capture"
    ? "Drop a photo of a flat material here, or click to pick one"
    : "Optional: drop a reference image (or write a prompt below)";
  $("mask-box").hidden = task !== "capture" || !state.maskKey;
}
for (const b of document.querySelectorAll(".tab")) b.addEventListener("click", () => setTask(b.dataset.task));

const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => {
  e.preventDefault(); drop.classList.remove("over");
  if (e.dataTransfer.files.length) { $("photo").files = e.dataTransfer.files; showPick(); }
});
$("photo").addEventListener("change", showPick);
function showPick() {
  const f = $("photo").files[0];
  const img = $("drop-preview");
  if (!f) { img.hidden = true; return; }
  img.src = URL.createObjectURL(f); img.hidden = false;
  $("drop-text").textContent = f.name;
  setMaskPhoto(img.src, "upload");
}

// ------------------------------------------------------------------ mask brush
const maskCanvas = $("mask-canvas");
const maskCtx = maskCanvas.getContext("2d");
function setMaskPhoto(src, key) {
  if (state.maskKey === key) return;
  state.maskKey = key;
  const img = $("mask-photo");
  img.onload = () => {
    const scale = Math.min(1, 1024 / Math.max(img.naturalWidth, img.naturalHeight));
    maskCanvas.width = Math.round(img.naturalWidth * scale);
    maskCanvas.height = Math.round(img.naturalHeight * scale);
    clearMask();
  };
  img.src = src;
  $("mask-box").hidden = state.task !== "capture";
}
function clearMask() { maskCtx.clearRect(0, 0, maskCanvas.width, maskCanvas.height); state.painted = false; updateRegenerate(); }
function updateRegenerate() {
  const job = state.job;
  $("regenerate").disabled = !(state.painted && job && job.task === "capture" && job.photo && state.maskKey !== "upload");
}
let last = null;
function brushAt(e) {
  const r = maskCanvas.getBoundingClientRect();
  return [(e.clientX - r.left) * maskCanvas.width / r.width, (e.clientY - r.top) * maskCanvas.height / r.height,
          +$("brush-size").value * maskCanvas.width / r.width];
}
function paint(e) {
  const [x, y, size] = brushAt(e);
  maskCtx.globalCompositeOperation = $("erase").checked ? "destination-out" : "source-over";
  maskCtx.strokeStyle = maskCtx.fillStyle = "#fff";
  maskCtx.lineWidth = size; maskCtx.lineCap = "round";
  maskCtx.beginPath();
  if (last) { maskCtx.moveTo(last[0], last[1]); maskCtx.lineTo(x, y); maskCtx.stroke(); }
  else { maskCtx.arc(x, y, size / 2, 0, 2 * Math.PI); maskCtx.fill(); }
  last = [x, y];
  if (!$("erase").checked) state.painted = true;
  updateRegenerate();
}
maskCanvas.addEventListener("pointerdown", (e) => { maskCanvas.setPointerCapture(e.pointerId); last = null; paint(e); });
maskCanvas.addEventListener("pointermove", (e) => { if (e.buttons & 1) paint(e); });
maskCanvas.addEventListener("pointerup", () => { last = null; });
$("clear-mask").addEventListener("click", clearMask);
function maskBlob() {  // white on black, the photo's shape
  const c = document.createElement("canvas");
  c.width = maskCanvas.width; c.height = maskCanvas.height;
  const ctx = c.getContext("2d");
  ctx.fillStyle = "#000"; ctx.fillRect(0, 0, c.width, c.height);
  ctx.drawImage(maskCanvas, 0, 0);
  return new Promise((resolve) => c.toBlob(resolve, "image/png"));
}
function formOptions(fd) {
  for (const k of ["size", "steps", "samples", "average", "seed", "colour", "even_light", "relief", "metal_floor"]) if ($(k).value !== "") fd.append(k, $(k).value);
  fd.append("tileable", $("tileable").checked ? "true" : "false");
}
async function post(fd) {
  const r = await fetch("/api/jobs", { method: "POST", body: fd });
  const doc = await r.json();
  if (!r.ok) throw new Error(doc.error || r.statusText);
  return doc;
}
$("regenerate").addEventListener("click", async () => {
  const job = state.job, res = job.results[state.result];
  showError("");
  const fd = new FormData();
  fd.append("task", "capture");
  fd.append("source", job.id);
  formOptions(fd);
  fd.set("seed", String(res.seed));
  fd.set("samples", "1");
  fd.append("mask", await maskBlob(), "mask.png");
  $("regenerate").disabled = true;
  try {
    const doc = await post(fd);
    state.before = { job, res };
    state.adopt = doc.id;
    follow(doc.id);
    refreshHistory();
  } catch (err) { showError(err.message); updateRegenerate(); }
});

function showError(msg) { $("error").textContent = msg || ""; $("error").hidden = !msg; }

$("form").addEventListener("submit", async (e) => {
  e.preventDefault(); showError("");
  const fd = new FormData();
  fd.append("task", state.task);
  const f = $("photo").files[0];
  if (f) fd.append("photo", f);
  if (state.task === "capture" && !f) return showError("Pick a photo first.");
  formOptions(fd);
  if (state.task === "generate" && $("prompt").value.trim()) fd.append("prompt", $("prompt").value.trim());
  if (state.task === "capture" && state.painted && state.maskKey === "upload") fd.append("mask", await maskBlob(), "mask.png");
  $("submit").disabled = true;
  try {
    const doc = await post(fd);
    state.before = null;
    if (state.task === "capture") state.adopt = doc.id;
    follow(doc.id);
    refreshHistory();
  } catch (err) { showError(err.message); }
  finally { $("submit").disabled = false; }
});

// ------------------------------------------------------------------ progress
function follow(id) {
  if (state.source) state.source.close();
  $("status").hidden = false;
  const src = new EventSource(`/api/jobs/${id}/events`);
  state.source = src;
  src.onmessage = (ev) => {
    const job = JSON.parse(ev.data);
    $("bar-fill").style.width = `${Math.round(100 * job.progress)}%`;
    let text = job.state;
    if (job.state === "queued") text = `queued (${job.position} ahead)`;
    if (job.state === "running") text = `${Math.round(100 * job.progress)}% ${job.message}`;
    $("status-text").textContent = text;
    $("cancel").hidden = !(job.state === "queued" || job.state === "running");
    $("cancel").onclick = () => fetch(`/api/jobs/${id}/cancel`, { method: "POST" });
    if (["done", "failed", "cancelled"].includes(job.state)) {
      src.close(); state.source = null;
      if (job.state === "failed") showError(job.error);
      if (job.state === "done") showJob(job);
      refreshHistory();
    }
  };
  src.onerror = () => { src.close(); state.source = null; };
}

// ------------------------------------------------------------------ results
const MAP_ORDER = ["render", "clay", "tiled", "basecolor", "normal", "height", "roughness", "metallic", "opacity"];
function fileUrl(job, res, name) { return `/api/jobs/${job.id}/files/${res.name}/${name}`; }

function showJob(job) {
  state.job = job; state.result = 0;
  $("empty").hidden = true; $("result").hidden = false;
  const sel = $("variation");
  sel.innerHTML = "";
  job.results.forEach((r, i) => { const o = document.createElement("option"); o.value = i; o.textContent = `variation ${i + 1}`; sel.appendChild(o); });
  sel.hidden = job.results.length < 2;
  sel.onchange = () => { state.result = +sel.value; showResult(); };
  if (job.photo) { $("photo-view").src = `/api/jobs/${job.id}/photo`; } else { $("photo-view").removeAttribute("src"); }
  if (job.task === "capture" && job.photo) {  // the mask is painted over this job's photo (kept for its own reruns)
    const key = job.source || job.id;
    if (state.adopt === job.id && (state.maskKey === "upload" || state.maskKey === key)) state.maskKey = key;
    else setMaskPhoto(`/api/jobs/${job.id}/photo`, key);
  }
  const before = state.before;
  $("compare").hidden = !(before && job.source === before.job.id);
  if (!$("compare").hidden) {
    $("compare-before").src = fileUrl(before.job, before.res, before.res.previews.render);
    $("compare-after").src = fileUrl(job, job.results[0], job.results[0].previews.render);
  }
  updateRegenerate();
  for (const li of document.querySelectorAll("#history li")) li.classList.toggle("active", li.dataset.id === job.id);
  showResult();
}

function showResult() {
  const job = state.job, res = job.results[state.result];
  $("result-info").textContent = `${res.size[0]}×${res.size[1]}, seed ${res.seed}, ${res.seconds.toFixed(1)} s`;
  for (const k of ["zip", "glb", "mtlx"]) $(`dl-${k}`).href = fileUrl(job, res, res.downloads[k]);
  const box = $("map-buttons"); box.innerHTML = "";
  const files = { ...res.previews, ...res.maps };
  for (const name of MAP_ORDER) {
    if (!files[name]) continue;
    const b = document.createElement("button");
    b.type = "button"; b.textContent = name; b.dataset.map = name;
    b.onclick = () => selectMap(name);
    box.appendChild(b);
  }
  selectMap(files[state.map] ? state.map : "render");
  viewer.load(res, (name) => fileUrl(job, res, name));
}

function selectMap(name) {
  const job = state.job, res = job.results[state.result];
  const files = { ...res.previews, ...res.maps };
  state.map = name;
  $("map-view").src = fileUrl(job, res, files[name]);
  $("map-caption").textContent = name;
  for (const b of document.querySelectorAll("#map-buttons button")) b.classList.toggle("active", b.dataset.map === name);
}

async function refreshHistory() {
  const r = await fetch("/api/jobs");
  if (!r.ok) return;
  const { jobs } = await r.json();
  const ul = $("history"); ul.innerHTML = "";
  for (const job of jobs) {
    const li = document.createElement("li");
    li.dataset.id = job.id;
    const img = document.createElement("img");
    if (job.state === "done" && job.results.length) img.src = fileUrl(job, job.results[0], job.results[0].previews.render);
    else if (job.photo) img.src = `/api/jobs/${job.id}/photo`;
    const label = document.createElement("span");
    const when = new Date(job.created * 1000).toLocaleTimeString();
    label.textContent = `${job.task} · ${job.state}${job.state === "queued" ? ` (${job.position} ahead)` : ""} · ${when}`;
    li.append(img, label);
    li.onclick = () => { if (job.state === "done") showJob(job); else if (job.state === "failed") showError(job.error); else follow(job.id); };
    ul.appendChild(li);
  }
  if (state.job && state.job.id) for (const li of ul.children) li.classList.toggle("active", li.dataset.id === state.job.id);
}

// ------------------------------------------------------------------ 3D preview
const viewer = { ready: null, load() {} };

async function setupViewer(info) {
  if (!info.three) {
    $("viewer-error").textContent = "3D preview unavailable: three.js is not installed (run `make setup`, which runs `npm ci`).";
    $("viewer-error").hidden = false;
    return;
  }
  const THREE = await import("three");
  const { OrbitControls } = await import("three/addons/controls/OrbitControls.js");
  const { EXRLoader } = await import("three/addons/loaders/EXRLoader.js");
  const canvas = $("viewer");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(2, window.devicePixelRatio));
  renderer.toneMapping = THREE.ACESFilmicToneMapping;
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x0d0f12);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
  camera.position.set(0, 0.6, 2.4);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = true;
  const pmrem = new THREE.PMREMGenerator(renderer);
  const envCache = {};
  const texLoader = new THREE.TextureLoader();
  const material = new THREE.MeshPhysicalMaterial({ color: 0xffffff });
  const geometries = {
    plane: new THREE.PlaneGeometry(2, 2, 192, 192),
    sphere: new THREE.SphereGeometry(0.9, 192, 96),
    cube: new THREE.BoxGeometry(1.3, 1.3, 1.3, 96, 96, 96),
  };
  const mesh = new THREE.Mesh(geometries.sphere, material);
  scene.add(mesh);
  let textures = [];

  function resize() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
      renderer.setSize(w, h, false); camera.aspect = w / h; camera.updateProjectionMatrix();
    }
  }
  function tiling() {
    const n = +$("tiling").value;
    for (const t of textures) { t.repeat.set(n, n); }
  }
  async function setEnv(name) {
    if (!envCache[name]) {
      const tex = await new EXRLoader().loadAsync(`/api/env/${name}.exr`);
      tex.mapping = THREE.EquirectangularReflectionMapping;
      envCache[name] = pmrem.fromEquirectangular(tex).texture;
      tex.dispose();
    }
    scene.environment = envCache[name];
  }
  for (const name of info.environments) { const o = document.createElement("option"); o.textContent = name; $("env").appendChild(o); }
  $("env").onchange = () => setEnv($("env").value);
  $("shape").onchange = () => {
    mesh.geometry = geometries[$("shape").value];
    mesh.rotation.x = $("shape").value === "plane" ? -Math.PI / 2 : 0;
  };
  $("tiling").oninput = tiling;
  $("rotation").oninput = () => { scene.environmentRotation.y = THREE.MathUtils.degToRad(+$("rotation").value); };
  $("displacement").oninput = () => { material.displacementScale = +$("displacement").value; material.displacementBias = -material.displacementScale / 2; };
  await setEnv(info.environments[0]);

  viewer.load = async (res, url) => {
    const load = async (name, srgb) => {
      const t = await texLoader.loadAsync(url(name));
      t.wrapS = t.wrapT = THREE.RepeatWrapping;
      t.colorSpace = srgb ? THREE.SRGBColorSpace : THREE.NoColorSpace;
      t.anisotropy = 4;
      return t;
    };
    const m = res.maps;
    const [map, normalMap, roughnessMap, metalnessMap, displacementMap, alphaMap] = await Promise.all([
      load(m.basecolor, true), load(m.normal, false), load(m.roughness, false), load(m.metallic, false),
      load(m.height, false), m.opacity ? load(m.opacity, false) : null]);
    for (const t of textures) t.dispose();
    textures = [map, normalMap, roughnessMap, metalnessMap, displacementMap, alphaMap].filter(Boolean);
    Object.assign(material, { map, normalMap, roughnessMap, metalnessMap, displacementMap, roughness: 1, metalness: 1 });
    material.alphaMap = res.has_alpha ? alphaMap : null;
    material.transparent = !!res.has_alpha;
    // the relief fitted to the normals, a fraction of the width; the plane is 2 units wide
    if (res.displacement_scale) $("displacement").value = Math.min(0.2, 2 * res.displacement_scale);
    material.displacementScale = +$("displacement").value;
    material.displacementBias = -material.displacementScale / 2;
    material.needsUpdate = true;
    tiling();
  };
  renderer.setAnimationLoop(() => { resize(); controls.update(); renderer.render(scene, camera); });
  window.__controlmatViewer = { renderer, scene, material, mesh };
}

// ------------------------------------------------------------------ start
(async () => {
  setTask("capture");
  const info = await (await fetch("/api/info")).json();
  $("model").textContent = `model: ${info.model}`;
  try { await setupViewer(info); }
  catch (err) { $("viewer-error").textContent = `3D preview failed: ${err.message}`; $("viewer-error").hidden = false; }
  await refreshHistory();
  document.body.dataset.ready = "1";
})();
