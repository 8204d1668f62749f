// skein report: the 3-D replay. three.js and its OrbitControls are text in this page; they are
// loaded from blob: URLs, so the page needs no server and makes no network request.
const text = (id) => document.getElementById(id).textContent;
const blobUrl = (src) => URL.createObjectURL(new Blob([src], { type: 'text/javascript' }));
const status = document.getElementById('status');
const hooks = { ready: false, errors: [] };
window.skeinReplay = hooks;
// Page-ready signal: `window.skeinReady` resolves, and <html data-ready="yes"> is set, once the
// replay has drawn its first frame; both say "error" (the promise rejects) if it cannot start.
let readyResolve, readyReject;
window.skeinReady = new Promise((resolve, reject) => { readyResolve = resolve; readyReject = reject; });
window.skeinReady.catch(() => {});

try {
  await main();
} catch (e) {
  status.textContent = 'The replay could not start: ' + e;
  status.classList.add('bad');
  document.documentElement.dataset.ready = 'error';
  readyReject(e);
  throw e;
}

async function main() {
  const threeUrl = blobUrl(text('three-src'));
  const orbitUrl = blobUrl(text('orbit-src').replace(/from\s*['"]three['"]/g, `from '${threeUrl}'`));
  const THREE = await import(threeUrl);
  const { OrbitControls } = await import(orbitUrl);

  const data = JSON.parse(text('skein-data'));
  const S = data.samples;
  const N = S.agents;
  const F = S.t.length;
  const bytes = (s) => {
    const bin = atob(s);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  };
  const P = new Float32Array(bytes(S.p).buffer);
  const R = new Float32Array(bytes(S.r).buffer);
  const A = bytes(S.active);
  const stride = Math.ceil(N / 8);
  const acting = (k, i) => (A[k * stride + (i >> 3)] >> (i & 7)) & 1;
  const Ds = data.safety_distance_m;

  // The scene's extent: every sample, reference and obstacle.
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  const grow = (x, d) => { if (Number.isFinite(x)) { lo[d] = Math.min(lo[d], x); hi[d] = Math.max(hi[d], x); } };
  for (const arr of [P, R]) for (let j = 0; j < arr.length; j++) grow(arr[j], j % 3);
  for (const o of data.obstacles) for (let d = 0; d < 3; d++) { grow(o.centre[d] - o.radius_m, d); grow(o.centre[d] + o.radius_m, d); }
  if (!Number.isFinite(lo[0])) throw new Error('no finite position in the samples');
  const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
  const size = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 2 * Ds, 1);
  // The swarm's own extent: its largest distance from its centroid over the run.
  const centroid = (arr, k, out) => {
    out.set(0, 0, 0);
    for (let i = 0; i < N; i++) out.x += arr[(k * N + i) * 3], out.y += arr[(k * N + i) * 3 + 1], out.z += arr[(k * N + i) * 3 + 2];
    return out.multiplyScalar(1 / N);
  };
  let spread = 0;
  const c0 = new THREE.Vector3();
  for (let k = 0; k < F; k += Math.max(1, Math.floor(F / 200))) {
    centroid(P, k, c0);
    for (let i = 0; i < N; i++) {
      const j = (k * N + i) * 3;
      const d = Math.hypot(P[j] - c0.x, P[j + 1] - c0.y, P[j + 2] - c0.z);
      if (Number.isFinite(d)) spread = Math.max(spread, d);
    }
  }
  const view = Math.min(size, Math.max(2.4 * spread, 4 * Ds));

  const stage = document.getElementById('stage');
  // Above 2000 agents, no multisampling: it costs more than the spheres themselves.
  const renderer = new THREE.WebGLRenderer({ antialias: N <= 2000, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  stage.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf7f8fa);
  const camera = new THREE.PerspectiveCamera(45, 1, size / 1000, size * 50);
  camera.up.set(0, 0, 1);
  const start = centroid(P, 0, new THREE.Vector3());
  camera.position.set(start.x + 0.9 * view, start.y - 1.3 * view, start.z + 0.8 * view);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(start);
  controls.update();
  const follow = document.getElementById('follow');
  const here = new THREE.Vector3();
  scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  sun.position.set(1, -1, 2);
  scene.add(sun);

  // Ground grid at the floor (or under the lowest point), and the ceiling.
  const gridZ = data.floor_m ?? lo[2] - 0.05 * size;
  const span = Math.pow(10, Math.ceil(Math.log10(size * 1.6)));
  const grid = new THREE.GridHelper(span, 20, 0xb8c0cc, 0xdde2e8);
  grid.rotation.x = Math.PI / 2;
  grid.position.set(centre.x, centre.y, gridZ);
  scene.add(grid);
  const plane = (z, colour) => {
    const m = new THREE.Mesh(new THREE.PlaneGeometry(size * 1.6, size * 1.6),
      new THREE.MeshBasicMaterial({ color: colour, transparent: true, opacity: 0.12, side: THREE.DoubleSide, depthWrite: false }));
    m.position.set(centre.x, centre.y, z);
    scene.add(m);
  };
  if (data.floor_m != null) plane(data.floor_m, 0x3a7d44);
  if (data.ceiling_m != null) plane(data.ceiling_m, 0x3f51b5);
  for (const o of data.obstacles) {
    const m = new THREE.Mesh(new THREE.SphereGeometry(o.radius_m, 32, 20),
      new THREE.MeshStandardMaterial({ color: 0x6b7280, transparent: true, opacity: 0.45, roughness: 0.8 }));
    m.position.set(...o.centre);
    scene.add(m);
  }
  const axes = new THREE.AxesHelper(size * 0.15);
  axes.position.set(lo[0], lo[1], gridZ);
  scene.add(axes);

  // Agents: a body, its safety sphere of radius D_s/2 (two touch at distance D_s) and its
  // reference, as instanced meshes so that 10 000 agents draw in three calls.
  const tableau = [0x1f77b4, 0xff7f0e, 0x2ca02c, 0xd62728, 0x9467bd, 0x8c564b, 0xe377c2, 0x7f7f7f, 0xbcbd22, 0x17becf];
  const colour = (i) => N <= 10 ? new THREE.Color(tableau[i]) : new THREE.Color().setHSL((i * 0.618034) % 1, 0.65, 0.45);
  const detail = N > 2000 ? [6, 4] : N > 200 ? [12, 8] : [20, 14];
  const bodyR = Math.max(Ds * 0.16, size * 0.004);
  const body = new THREE.InstancedMesh(new THREE.SphereGeometry(bodyR, ...detail), new THREE.MeshStandardMaterial({ roughness: 0.45 }), N);
  const shell = new THREE.InstancedMesh(new THREE.SphereGeometry(Ds / 2, ...detail),
    new THREE.MeshBasicMaterial({ transparent: true, opacity: 0.22, depthWrite: false }), N);
  const refs = new THREE.InstancedMesh(new THREE.OctahedronGeometry(bodyR * 0.9), new THREE.MeshBasicMaterial({ wireframe: true }), N);
  const idle = new THREE.Color(0x9db4cf);
  const hot = new THREE.Color(0xff3b1f);
  const white = new THREE.Color(0xffffff);
  const one = new THREE.Matrix4();
  for (let i = 0; i < N; i++) {
    for (const m of [body, shell, refs]) m.setMatrixAt(i, one);
    body.setColorAt(i, colour(i));
    refs.setColorAt(i, colour(i));
    shell.setColorAt(i, idle);
  }
  for (const m of [body, shell, refs]) {
    m.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
    m.frustumCulled = false;
    scene.add(m);
  }

  // Trails and the formation outline (the references in agent order, closed), for small swarms.
  const trails = [];
  let outline = null;
  if (data.trails) {
    for (let i = 0; i < N; i++) {
      const pts = new Float32Array(F * 3);
      for (let k = 0; k < F; k++) for (let d = 0; d < 3; d++) pts[3 * k + d] = P[(k * N + i) * 3 + d];
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(pts, 3));
      const line = new THREE.Line(g, new THREE.LineBasicMaterial({ color: colour(i), transparent: true, opacity: 0.55 }));
      line.frustumCulled = false;
      trails.push(line);
      scene.add(line);
    }
    if (N >= 3) {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(N * 3), 3));
      outline = new THREE.LineLoop(g, new THREE.LineDashedMaterial({ color: 0x444444, dashSize: Ds / 4, gapSize: Ds / 6 }));
      outline.frustumCulled = false;
      scene.add(outline);
    }
  }

  // Communication edges of the active topology, sender end light, receiver end dark.
  const maxEdges = Math.max(1, ...data.topologies.map((t) => t.edges.length));
  const edgeGeom = new THREE.BufferGeometry();
  edgeGeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(maxEdges * 6), 3).setUsage(THREE.DynamicDrawUsage));
  const edgeColours = new Float32Array(maxEdges * 6);
  for (let e = 0; e < maxEdges; e++) edgeColours.set([0.78, 0.8, 0.84, 0.12, 0.16, 0.24], 6 * e);
  edgeGeom.setAttribute('color', new THREE.BufferAttribute(edgeColours, 3));
  const edges = new THREE.LineSegments(edgeGeom, new THREE.LineBasicMaterial({ vertexColors: true }));
  edges.frustumCulled = false;
  scene.add(edges);

  const pos = new Float32Array(N * 3);
  const ref = new Float32Array(N * 3);
  let shown = 0;
  let selected = -1;

  function place(tNow) {
    // The sample interval holding tNow, and how far into it.
    let k = 0;
    let a = 0;
    if (tNow >= S.t[F - 1]) k = F - 1;
    else if (tNow > S.t[0]) {
      let lo2 = 0, hi2 = F - 1;
      while (hi2 - lo2 > 1) { const m = (lo2 + hi2) >> 1; if (S.t[m] <= tNow) lo2 = m; else hi2 = m; }
      k = lo2;
      a = (tNow - S.t[k]) / (S.t[k + 1] - S.t[k]);
    }
    const k1 = Math.min(k + 1, F - 1);
    for (let j = 0; j < N * 3; j++) {
      const x0 = P[k * N * 3 + j], x1 = P[k1 * N * 3 + j];
      pos[j] = x0 + a * (x1 - x0);
      const r0 = R[k * N * 3 + j], r1 = R[k1 * N * 3 + j];
      ref[j] = r0 + a * (r1 - r0);
    }
    const bm = body.instanceMatrix.array, sm = shell.instanceMatrix.array, rm = refs.instanceMatrix.array;
    let active = 0;
    for (let i = 0; i < N; i++) {
      for (let d = 0; d < 3; d++) { bm[16 * i + 12 + d] = pos[3 * i + d]; sm[16 * i + 12 + d] = pos[3 * i + d]; rm[16 * i + 12 + d] = ref[3 * i + d]; }
      const on = acting(k, i);
      active += on;
      shell.setColorAt(i, i === selected ? white : on ? hot : idle);
    }
    for (const m of [body, shell, refs]) m.instanceMatrix.needsUpdate = true;
    shell.instanceColor.needsUpdate = true;
    for (const line of trails) line.geometry.setDrawRange(0, k + 1);
    if (outline) {
      outline.geometry.attributes.position.array.set(ref);
      outline.geometry.attributes.position.needsUpdate = true;
      outline.computeLineDistances();
    }
    const topo = data.topologies[S.mode[k]];
    const ea = edgeGeom.attributes.position.array;
    topo.edges.forEach(([from, to], e) => {
      for (let d = 0; d < 3; d++) { ea[6 * e + d] = pos[3 * from + d]; ea[6 * e + 3 + d] = pos[3 * to + d]; }
    });
    edgeGeom.setDrawRange(0, 2 * topo.edges.length);
    edgeGeom.attributes.position.needsUpdate = true;
    if (follow.checked) {
      // Keep the camera's offset from the swarm's centroid: orbiting still works.
      here.set(0, 0, 0);
      for (let i = 0; i < N; i++) here.x += pos[3 * i], here.y += pos[3 * i + 1], here.z += pos[3 * i + 2];
      here.multiplyScalar(1 / N);
      if (Number.isFinite(here.x + here.y + here.z)) {
        camera.position.add(here).sub(controls.target);
        controls.target.copy(here);
        controls.update();
      }
    }
    shown = k;
    clock.textContent = `t = ${tNow.toFixed(2)} s · topology ${topo.name}${topo.drawn ? '' : ` (${topo.edge_count} edges, not drawn)`} · filter acting on ${active} of ${N}`;
    if (selected >= 0) describe(selected, tNow, k);
  }

  // The clicked agent: its nearest neighbour and tracking error at the time shown.
  const info = document.getElementById('info');
  function describe(i, tNow, k) {
    let best = Infinity, who = -1;
    for (let j = 0; j < N; j++) {
      if (j === i) continue;
      const dx = pos[3 * j] - pos[3 * i], dy = pos[3 * j + 1] - pos[3 * i + 1], dz = pos[3 * j + 2] - pos[3 * i + 2];
      const d = Math.hypot(dx, dy, dz);
      if (d < best) { best = d; who = j; }
    }
    const err = Math.hypot(pos[3 * i] - ref[3 * i], pos[3 * i + 1] - ref[3 * i + 1], pos[3 * i + 2] - ref[3 * i + 2]);
    const near = who < 0 ? 'no other agent' : `UAV ${who + 1} at <b>${best.toFixed(3)} m</b>${best < Ds ? ' <span class="bad">(below D<sub>s</sub>)</span>' : ''}`;
    info.innerHTML = `<b>UAV ${i + 1}</b> at t = ${tNow.toFixed(2)} s<br>nearest neighbour: ${near}<br>` +
      `tracking error ‖p − r‖: <b>${err.toFixed(3)} m</b><br>filter acting in this sample: ${acting(k, i) ? 'yes' : 'no'}` +
      `<br><span class="note">from the replay's samples; summary.json has every step</span>`;
    info.hidden = false;
  }

  const slider = document.getElementById('slider');
  const play = document.getElementById('play');
  const speed = document.getElementById('speed');
  const clock = document.getElementById('clock');
  slider.max = String(F - 1);
  let tNow = S.t[0];
  let playing = false;
  let last = null;
  let dirty = true;
  // What the canvas holds: frames drawn so far and the sample of the last one (for the test,
  // which waits on these rather than on the clock).
  let frames = 0;
  let drawnSample = -1;
  function draw() {
    renderer.render(scene, camera);
    frames += 1;
    drawnSample = shown;
  }

  function resize() {
    const w = Math.max(stage.clientWidth, 320);
    const h = Math.round(Math.min(Math.max(w * 0.58, 320), 720));
    renderer.setSize(w, h);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    dirty = true;
  }
  window.addEventListener('resize', resize);
  resize();
  controls.addEventListener('change', () => { dirty = true; });
  follow.addEventListener('change', () => {
    if (!follow.checked) {
      // The whole flight in view.
      camera.position.set(centre.x + 0.9 * size, centre.y - 1.3 * size, centre.z + 0.8 * size);
      controls.target.copy(centre);
      controls.update();
    }
    place(tNow);
    dirty = true;
  });
  slider.addEventListener('input', () => { tNow = S.t[Number(slider.value)]; place(tNow); dirty = true; });
  play.addEventListener('click', () => {
    playing = !playing;
    if (playing && tNow >= S.t[F - 1]) tNow = S.t[0];
    play.textContent = playing ? 'Pause' : 'Play';
    last = null;
  });

  const ray = new THREE.Raycaster();
  let down = null;
  renderer.domElement.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  renderer.domElement.addEventListener('pointerup', (e) => {
    if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
    const box = renderer.domElement.getBoundingClientRect();
    ray.setFromCamera(new THREE.Vector2(((e.clientX - box.left) / box.width) * 2 - 1, -((e.clientY - box.top) / box.height) * 2 + 1), camera);
    shell.computeBoundingSphere();
    const hit = ray.intersectObject(shell)[0];
    selected = hit ? hit.instanceId : -1;
    if (selected < 0) info.hidden = true;
    place(tNow);
    dirty = true;
  });

  function frame(now) {
    if (playing) {
      if (last !== null) tNow += ((now - last) / 1000) * Number(speed.value);
      last = now;
      if (tNow >= S.t[F - 1]) { tNow = S.t[F - 1]; playing = false; play.textContent = 'Play'; }
      place(tNow);
      slider.value = String(shown);
      dirty = true;
    }
    if (dirty) { draw(); dirty = false; }
    requestAnimationFrame(frame);
  }

  // The legend and what the replay leaves out.
  const notes = [];
  if (!data.trails) notes.push(`trails and the formation outline are drawn for at most 200 agents (this run has ${N})`);
  for (const t of data.topologies) if (!t.drawn) notes.push(`topology ${t.name}: ${t.edge_count} edges, too many to draw`);
  document.getElementById('legend').innerHTML =
    '<b>Legend</b><br>● UAV · ◇ its reference<br><span style="color:#5f86b3">◯</span> safety sphere, radius D<sub>s</sub>/2 = ' + (Ds / 2) + ' m' +
    '<br><span style="color:#ff3b1f">◯</span> the filter is changing this UAV\'s input<br>— communication edge, light sender → dark receiver' +
    (data.trails ? '<br>— trail · - - formation shape' : '') + '<br>click a UAV for its nearest neighbour';
  // Measured between samples, the closest approach can fall inside a hold, between two samples.
  const inside = data.measured_continuous ? 4 : 2;
  const closest = N >= 2 ? ` The closest pair of the run: UAVs ${data.min_distance_pair[0]} and ${data.min_distance_pair[1]}, ${data.min_distance_m.toFixed(4)} m at t = ${data.min_distance_time_s.toFixed(inside)} s${data.measured_continuous ? ' (measured between samples too)' : ''}.` : '';
  status.textContent = `${F} samples, one every ${S.every_steps} steps (interpolated while playing); a sphere lights when the filter acted in its sample's interval.${closest}` +
    (notes.length ? ' Not drawn: ' + notes.join('; ') + '.' : '');

  place(tNow);
  draw();
  requestAnimationFrame(frame);

  // For the browser test: show a sample and report what is drawn.
  Object.assign(hooks, {
    samples: F,
    agents: N,
    setSample(k) { slider.value = String(k); slider.dispatchEvent(new Event('input')); draw(); },
    screenPositions() {
      const v = new THREE.Vector3();
      const box = renderer.domElement.getBoundingClientRect();
      return Array.from({ length: N }, (_, i) => {
        v.set(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]).project(camera);
        return [box.left + ((v.x + 1) / 2) * box.width, box.top + ((1 - v.y) / 2) * box.height];
      });
    },
    shown: () => shown,
    // The frames drawn so far, and the sample the last one showed.
    drawn: () => ({ frames, sample: drawnSample }),
    ready: true,
  });
  document.documentElement.dataset.ready = 'yes';
  readyResolve();
}
