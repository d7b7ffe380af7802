// WIR3D result viewer: 3D curves (stage I, II, its texture strokes, refine), the mesh, and curve-handle deformation.
// Loaded by viewer.html with `run(THREE, data)`; everything it needs is in the page (no network).
// Deformation = pipeline/apps/deform.py: each vertex moves by the weighted sum of the displacements of
// its top-k sampled curve points (weights exported by the Python side), in float64.

function decode(b64, Type) {
  if (b64 === null || b64 === undefined) return null;
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

function bernstein(S) {
  const B = new Float64Array(S * 4);
  for (let s = 0; s < S; s++) {
    const t = S === 1 ? 0 : s / (S - 1), u = 1 - t;
    B[4 * s] = u * u * u; B[4 * s + 1] = 3 * u * u * t; B[4 * s + 2] = 3 * u * t * t; B[4 * s + 3] = t * t * t;
  }
  return B;
}

export function run(THREE, data) {
  const params = new URLSearchParams(location.hash.slice(1));
  const el = (id) => document.getElementById(id);
  const canvas = el('view');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setClearColor(0xffffff, 1);
  const scene = new THREE.Scene();
  const cam = new THREE.PerspectiveCamera(data.camera.fov_deg, 1, 0.01, 100);
  scene.add(new THREE.AmbientLight(0xffffff, 1.2));
  const key = new THREE.DirectionalLight(0xffffff, 2.0);
  key.position.set(-0.6, 0.8, 1.0);
  cam.add(key);
  scene.add(cam);

  const center = data.normalization.center, scale = data.normalization.scale;
  const rot = data.normalization.rotation || null;  // R: the file's axes -> y-up; original = R^T (p scale + center)
  const S = data.deform.samples_per_curve;
  const B = bernstein(S);
  const N = data.curves.length;
  const rest = data.curves.map((c) => c.map((p) => p.slice()));
  const curves = data.curves.map((c) => c.map((p) => p.slice()));
  const edits = [];

  // ---- curves: one tube per curve, one group per stage -------------------------------------------
  const stageGroups = {};
  const tubes = [], ghosts = [];
  const tubeRadius = 0.006;
  function tubeGeometry(cp) {
    const v = cp.map((p) => new THREE.Vector3(p[0], p[1], p[2]));
    return new THREE.TubeGeometry(new THREE.CubicBezierCurve3(v[0], v[1], v[2], v[3]), 48, tubeRadius, 6, false);
  }
  const groupOf = (i) => String((data.groups || data.stages)[i]);   // a stage, or "texture" (texture strokes)
  for (let i = 0; i < N; i++) {
    const s = groupOf(i);
    if (!stageGroups[s]) {
      stageGroups[s] = new THREE.Group();
      scene.add(stageGroups[s]);
    }
    const mat = new THREE.MeshLambertMaterial({ color: data.colors[s] || '#000000', emissive: data.colors[s] || '#000000',
                                                emissiveIntensity: 0.35 });
    const tube = new THREE.Mesh(tubeGeometry(curves[i]), mat);
    tube.renderOrder = 1;
    stageGroups[s].add(tube);
    tubes.push(tube);
    // x-ray: the parts hidden by the surface, faint (the pipeline draws curves without occlusion too)
    const ghost = new THREE.Mesh(tube.geometry, new THREE.MeshBasicMaterial({ color: data.colors[s] || '#000000',
      transparent: true, opacity: 0.3, depthTest: false, depthWrite: false }));
    ghost.renderOrder = 2;
    stageGroups[s].add(ghost);
    ghosts.push(ghost);
  }

  // ---- control-point handles (deform mode) -------------------------------------------------------
  const handleGroup = new THREE.Group();
  handleGroup.visible = false;
  scene.add(handleGroup);
  const handleGeo = new THREE.SphereGeometry(0.011, 12, 8);
  const handleMat = new THREE.MeshBasicMaterial({ color: 0x111111, depthTest: false });
  const handleHot = new THREE.MeshBasicMaterial({ color: 0xd81b60, depthTest: false });
  const handles = [];
  const polyMat = new THREE.LineBasicMaterial({ color: 0x888888, depthTest: false, transparent: true, opacity: 0.45 });
  const polys = [];
  for (let i = 0; i < N; i++) {
    for (let j = 0; j < 4; j++) {
      const h = new THREE.Mesh(handleGeo, handleMat);
      h.position.set(...curves[i][j]);
      h.userData = { curve: i, cp: j };
      h.renderOrder = 3;
      handleGroup.add(h);
      handles.push(h);
    }
    const g = new THREE.BufferGeometry().setFromPoints(curves[i].map((p) => new THREE.Vector3(...p)));
    const line = new THREE.Line(g, polyMat);
    line.renderOrder = 2;
    handleGroup.add(line);
    polys.push(line);
  }

  // ---- mesh and skinning --------------------------------------------------------------------------
  let mesh = null, restV = null, curV = null, perCurve = null;
  if (data.mesh) {
    const v32 = decode(data.mesh.vertices, Float32Array);
    const faces = decode(data.mesh.faces, Uint32Array);
    const uv = decode(data.mesh.uv, Float32Array);
    restV = Float64Array.from(v32);
    curV = Float64Array.from(v32);
    const geo = new THREE.BufferGeometry();
    geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(v32), 3));
    geo.setIndex(new THREE.BufferAttribute(faces, 1));
    if (uv) geo.setAttribute('uv', new THREE.BufferAttribute(uv, 2));
    const colors = decode(data.mesh.colors, Float32Array);
    if (colors) geo.setAttribute('color', new THREE.BufferAttribute(colors, 3));
    geo.computeVertexNormals();
    const mat = new THREE.MeshStandardMaterial({ color: colors ? 0xffffff : 0xd8d8d8, roughness: 0.85, metalness: 0.0,
                                                 vertexColors: !!colors,
                                                 polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
                                                 side: THREE.DoubleSide });
    if (data.mesh.texture && uv) {
      const img = new Image();
      img.onload = () => { const t = new THREE.Texture(img); t.colorSpace = THREE.SRGBColorSpace; t.flipY = true;
                           t.needsUpdate = true; mat.map = t; mat.color.set(0xffffff); mat.needsUpdate = true; draw(); };
      img.src = data.mesh.texture;
    }
    mesh = new THREE.Mesh(geo, mat);
    scene.add(mesh);
    if (data.skin) {
      // per curve: (vertex, sample, weight) triples of the vertices that have weight on its points
      const k = data.skin.k, idx = decode(data.skin.index, Uint32Array), w = decode(data.skin.weight, Float32Array);
      perCurve = Array.from({ length: N }, () => ({ v: [], j: [], w: [] }));
      for (let v = 0; v < idx.length / k; v++) {
        for (let q = 0; q < k; q++) {
          const j = idx[v * k + q], c = Math.floor(j / S), e = perCurve[c];
          e.v.push(v); e.j.push(j - c * S); e.w.push(w[v * k + q]);
        }
      }
    }
  }

  function setControlPoint(c, j, p) {
    const old = curves[c].map((q) => q.slice());
    curves[c][j] = [p[0], p[1], p[2]];
    if (perCurve && restV) {
      const d = [0, 1, 2].map((a) => [0, 1, 2, 3].map((m) => curves[c][m][a] - old[m][a]));
      const e = perCurve[c];
      for (let n = 0; n < e.v.length; n++) {
        const s = e.j[n], wt = e.w[n], b0 = B[4 * s], b1 = B[4 * s + 1], b2 = B[4 * s + 2], b3 = B[4 * s + 3];
        for (let a = 0; a < 3; a++) {
          const da = d[a];
          curV[3 * e.v[n] + a] += wt * (b0 * da[0] + b1 * da[1] + b2 * da[2] + b3 * da[3]);
        }
      }
      const pos = mesh.geometry.attributes.position;
      pos.array.set(curV);
      pos.needsUpdate = true;
      mesh.geometry.computeVertexNormals();
    }
    tubes[c].geometry.dispose();
    tubes[c].geometry = ghosts[c].geometry = tubeGeometry(curves[c]);
    handles[4 * c + j].position.set(p[0], p[1], p[2]);
    polys[c].geometry.setFromPoints(curves[c].map((q) => new THREE.Vector3(...q)));
    edits.push({ curve: c, control_point: j, position: toOriginal(p) });
  }
  const unrotate = (q) => (rot ? [0, 1, 2].map((a) => rot[0][a] * q[0] + rot[1][a] * q[1] + rot[2][a] * q[2]) : q);
  const toOriginal = (p) => unrotate([0, 1, 2].map((a) => p[a] * scale + center[a]));

  // ---- camera: orbit around the origin in the pipeline's convention (elev, azim, radius) ------------
  const num = (k, d) => (params.has(k) && isFinite(+params.get(k)) ? +params.get(k) : d);
  const orbit = { elev: num('elev', data.camera.elev), azim: num('azim', data.camera.azim),
                  radius: num('radius', data.camera.radius) };
  function place() {
    const e = orbit.elev * Math.PI / 180, a = orbit.azim * Math.PI / 180, r = orbit.radius;
    cam.position.set(r * Math.cos(e) * Math.cos(a), r * Math.sin(e), r * Math.cos(e) * Math.sin(a));
    cam.up.set(0, 1, 0);
    cam.lookAt(0, 0, 0);
    cam.updateMatrixWorld();
  }
  function resize() {
    const w = canvas.clientWidth || window.innerWidth, h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    cam.aspect = w / h;
    cam.updateProjectionMatrix();
  }
  function draw() { resize(); place(); renderer.render(scene, cam); }

  // ---- interaction ----------------------------------------------------------------------------------
  const ray = new THREE.Raycaster();
  let deformMode = false, drag = null, forcedHandle = null;
  function ndc(ev) {
    const r = canvas.getBoundingClientRect();
    return new THREE.Vector2(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  }
  function pickHandle(ev) {
    // the control point nearest to the pointer on screen, within 12 px (curves of hidden stages excluded)
    let best = null, bestD = 12;
    for (const h of handles) {
      if (!stageGroups[groupOf(h.userData.curve)].visible) continue;
      const [x, y] = screenOf(h.position.toArray());
      const d = Math.hypot(x - ev.clientX, y - ev.clientY);
      if (d < bestD) { best = h; bestD = d; }
    }
    return best;
  }
  canvas.addEventListener('pointerdown', (ev) => {
    const h = deformMode ? (forcedHandle || pickHandle(ev)) : null;
    forcedHandle = null;
    if (h) {
      ray.setFromCamera(ndc(ev), cam);
      const normal = new THREE.Vector3();
      cam.getWorldDirection(normal);
      const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(normal, h.position);
      const onPlane = ray.ray.intersectPlane(plane, new THREE.Vector3()) || h.position.clone();
      drag = { kind: 'handle', h, plane, offset: h.position.clone().sub(onPlane) };
      h.material = handleHot;
      draw();
      return;
    }
    drag = { kind: 'orbit', x: ev.clientX, y: ev.clientY };
  });
  window.addEventListener('pointermove', (ev) => {
    if (!drag) return;
    if (drag.kind === 'orbit') {
      orbit.azim += (ev.clientX - drag.x) * 0.4;
      orbit.elev = Math.max(-89, Math.min(89, orbit.elev + (ev.clientY - drag.y) * 0.4));
      drag.x = ev.clientX; drag.y = ev.clientY;
    } else {
      ray.setFromCamera(ndc(ev), cam);
      const q = ray.ray.intersectPlane(drag.plane, new THREE.Vector3());
      if (q) {
        q.add(drag.offset);
        setControlPoint(drag.h.userData.curve, drag.h.userData.cp, [q.x, q.y, q.z]);
        status();
      }
    }
    draw();
  });
  window.addEventListener('pointerup', () => {
    if (drag && drag.kind === 'handle') drag.h.material = handleMat;
    drag = null;
    draw();
  });
  canvas.addEventListener('wheel', (ev) => {
    ev.preventDefault();
    orbit.radius = Math.max(0.3, Math.min(20, orbit.radius * Math.exp(ev.deltaY * 0.001)));
    draw();
  }, { passive: false });
  window.addEventListener('resize', draw);

  // ---- toolbar ---------------------------------------------------------------------------------------
  const bar = el('toggles');
  function toggle(label, color, on, fn) {
    const l = document.createElement('label');
    const box = document.createElement('input');
    box.type = 'checkbox'; box.checked = on;
    box.addEventListener('change', () => { fn(box.checked); draw(); });
    l.appendChild(box);
    if (color) { const sw = document.createElement('span'); sw.className = 'swatch'; sw.style.background = color; l.appendChild(sw); }
    l.appendChild(document.createTextNode(label));
    bar.appendChild(l);
    return box;
  }
  for (const s of Object.keys(stageGroups)) {
    const n = curves.filter((_, i) => groupOf(i) === s).length;
    toggle(`${data.stage_names[s] || 'stage ' + s} (${n})`, data.colors[s], true, (on) => { stageGroups[s].visible = on; });
  }
  const xray = toggle('x-ray', null, params.get('xray') !== '0', (on) => { for (const g of ghosts) g.visible = on; });
  for (const g of ghosts) g.visible = xray.checked;
  const meshOn = params.get('mesh') !== '0';
  if (mesh) { mesh.visible = meshOn; toggle('mesh', null, meshOn, (on) => { mesh.visible = on; }); }
  const deformBox = toggle("deform", null, false, (on) => setDeform(on));
  deformBox.id = 'deform-toggle';
  if (!perCurve) deformBox.disabled = true;
  el('reset').addEventListener('click', () => {
    for (let c = 0; c < N; c++) for (let j = 0; j < 4; j++) if (curves[c][j].some((x, a) => x !== rest[c][j][a])) setControlPoint(c, j, rest[c][j]);
    if (curV) { curV.set(restV); }
    edits.length = 0;
    status();
    draw();
  });
  function editFile() {
    // the last position of every moved control point: the same deformation (it is linear in the moves)
    const last = new Map();
    for (const e of edits) last.set(`${e.curve}/${e.control_point}`, e);
    return [...last.values()];
  }
  el('save').addEventListener('click', () => {
    const blob = new Blob([JSON.stringify(editFile(), null, 1)], { type: 'application/json' });
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob); a.download = 'edit.json'; a.click();
  });
  function setDeform(on) { deformMode = on; handleGroup.visible = on; deformBox.checked = on; status(); }
  function status() {
    el('status').textContent = deformMode ? `deform mode: ${edits.length} control-point moves` : '';
  }

  // ---- page hook for scripted use (tests, screenshots) -------------------------------------------------
  function screenOf(p) {
    const v = new THREE.Vector3(p[0], p[1], p[2]).project(cam), r = canvas.getBoundingClientRect();
    return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
  }
  function fire(type, x, y, target) {
    target.dispatchEvent(new PointerEvent(type, { clientX: x, clientY: y, bubbles: true, pointerId: 1, isPrimary: true,
                                                  button: 0, buttons: type === 'pointerup' ? 0 : 1 }));
  }
  const api = {
    ready: true,
    counts: () => Object.fromEntries(Object.keys(stageGroups).map((s) => [s, curves.filter((_, i) => groupOf(i) === s).length])),
    setDeformMode: (on) => { setDeform(!!on); draw(); },
    controlPointScreen: (c, j) => screenOf(curves[c][j]),
    drag(c, j, dx, dy, steps = 5) {
      const [x, y] = screenOf(curves[c][j]);
      forcedHandle = handles[4 * c + j];  // exactly this control point, even if another one covers it
      fire('pointerdown', x, y, canvas);
      for (let s = 1; s <= steps; s++) fire('pointermove', x + dx * s / steps, y + dy * s / steps, window);
      fire('pointerup', x + dx, y + dy, window);
    },
    controlPoint: (c, j, frame = 'original') => (frame === 'original' ? toOriginal(curves[c][j]) : curves[c][j].slice()),
    vertices(frame = 'original') {
      if (!curV) return [];
      if (frame !== 'original') return Array.from(curV);
      const out = new Array(curV.length);
      for (let i = 0; i < curV.length; i += 3) {
        const o = toOriginal([curV[i], curV[i + 1], curV[i + 2]]);
        out[i] = o[0]; out[i + 1] = o[1]; out[i + 2] = o[2];
      }
      return out;
    },
    edits: () => edits.map((e) => ({ ...e })),
    editFile,
    draw,
  };
  window.__wir3d = api;
  draw();

  if (params.get('deform') === '1') setDeform(true);
  if (params.get('test') === 'drag') {
    // #test=drag&curve=C&cp=J&dx=PX&dy=PX: drag one handle, write what happened into #wir3d-test
    setDeform(true);
    draw();
    const c = +params.get('curve'), j = +params.get('cp');
    const before = api.controlPoint(c, j);
    api.drag(c, j, +params.get('dx'), +params.get('dy'));
    const out = { curve: c, cp: j, before, after: api.controlPoint(c, j), edits: api.edits().length,
                  vertices: api.vertices('original'), n_vertices: curV ? curV.length / 3 : 0 };
    el('wir3d-test').textContent = JSON.stringify(out);
  }
  document.body.dataset.ready = '1';
}
