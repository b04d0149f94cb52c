// rtbench live view: steer the camera, show the frames. Protocol: rtbench/view/protocol.py.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("view"), ctx = canvas.getContext("2d");
  const DEG_PER_PX = 0.4, PAN_PER_PX = 0.004, KEY_DEG = 5, KEY_ZOOM = 1.1;
  const cam = { yaw: 0, pitch: 0, zoom: 1, pan: [0, 0] };
  let seq = 0, dirty = false, ws = null;
  const sentAt = new Map();          // seq -> performance.now() when sent
  const arrivals = [];               // receive times of the last second's frames
  let frames = 0, drawing = false, pendingBlob = null;

  function connect() {
    ws = new WebSocket(`ws://${location.host}/ws`);
    ws.binaryType = "arraybuffer";
    ws.onmessage = (ev) => (typeof ev.data === "string" ? onText(JSON.parse(ev.data)) : onFrame(ev.data));
    ws.onclose = () => { say("disconnected: the server stopped (or another page holds it)", 0); };
  }

  let noticeTimer = null;
  function say(text, ms) {     // a notice, cleared after ms (0: kept)
    $("notice").textContent = text;
    clearTimeout(noticeTimer);
    if (ms) noticeTimer = setTimeout(() => { $("notice").textContent = ""; }, ms);
  }

  function fill(sel, values, current) {
    sel.replaceChildren(...values.map((v) => new Option(v, v, false, v === current)));
  }

  function onText(m) {
    if (m.t === "hello") {
      $("scene").textContent = m.scene;
      fill($("resolution"), m.options.resolutions, m.state.resolution);
      fill($("backend"), m.options.backends, m.state.backend);
      fill($("effect"), m.options.effects, m.state.effect);
      const c = m.state.camera;
      if (seq === 0) { Object.assign(cam, { yaw: c.yaw, pitch: c.pitch, zoom: c.zoom, pan: c.pan }); }
      seq = Math.max(seq, c.seq);
    } else if (m.t === "notice") {
      say(m.message, 4000);
    }
  }

  function onFrame(buf) {
    const now = performance.now();
    const n = new DataView(buf).getUint32(0);
    const h = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
    frames += 1;
    arrivals.push(now);
    while (arrivals.length && now - arrivals[0] > 1000) arrivals.shift();
    const span = arrivals.length > 1 ? (now - arrivals[0]) / 1000 : 0;
    const t0 = sentAt.get(h.seq);
    if (t0 !== undefined) {       // the first frame showing this camera message
      const latency = now - t0;
      $("latency").textContent = latency.toFixed(1);
      $("transfer").textContent = Math.max(0, latency - h.server_ms).toFixed(1);
      for (const k of sentAt.keys()) if (k <= h.seq) sentAt.delete(k);
    }
    $("render").textContent = h.render_ms.toFixed(2);
    $("clock").textContent = h.clock === "gpu" ? "(GPU time)" : "(wall time)";
    $("download").textContent = h.download_ms.toFixed(2);
    $("encode").textContent = h.encode_ms.toFixed(2);
    $("fps").textContent = span > 0 ? ((arrivals.length - 1) / span).toFixed(1) : "-";
    $("frames").textContent = frames;
    $("dropped").textContent = h.dropped;
    $("backend-now").textContent = h.backend;
    $("size").textContent = `${h.w}x${h.h}`;
    $("fmt").textContent = h.fmt;
    if (canvas.width !== h.w || canvas.height !== h.h) { canvas.width = h.w; canvas.height = h.h; fit(); }
    // newest frame only: a frame that arrives while one is decoding replaces the waiting one
    pendingBlob = new Blob([new Uint8Array(buf, 4 + n)], { type: `image/${h.fmt}` });
    if (!drawing) draw();
  }

  // the frame as large as the window allows, its aspect kept (the pixels are the backend's)
  function fit() {
    const k = Math.min(window.innerWidth / canvas.width, window.innerHeight / canvas.height);
    canvas.style.width = `${Math.floor(canvas.width * k)}px`;
    canvas.style.height = `${Math.floor(canvas.height * k)}px`;
  }
  window.addEventListener("resize", fit);

  async function draw() {
    drawing = true;
    while (pendingBlob) {
      const blob = pendingBlob; pendingBlob = null;
      try {
        const bmp = await createImageBitmap(blob);
        ctx.drawImage(bmp, 0, 0);
        bmp.close();
      } catch (e) { say("a frame could not be decoded", 4000); }
    }
    drawing = false;
    canvas.dataset.drawn = String(frames);
  }

  // at most one camera message per animation frame: the newest state
  function tick() {
    if (dirty && ws && ws.readyState === WebSocket.OPEN) {
      dirty = false;
      seq += 1;
      sentAt.set(seq, performance.now());
      if (sentAt.size > 1000) sentAt.delete(sentAt.keys().next().value);
      ws.send(JSON.stringify({ t: "camera", seq, yaw: cam.yaw, pitch: cam.pitch, zoom: cam.zoom, pan: cam.pan }));
    }
    requestAnimationFrame(tick);
  }
  const moved = () => { dirty = true; };
  const clampPitch = () => { cam.pitch = Math.max(-170, Math.min(170, cam.pitch)); };

  // mouse and touch through pointer events: one pointer orbits (or pans with the right button
  // or shift), two pointers pinch to zoom and move together to pan
  const pointers = new Map();
  let pinch = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey });
    canvas.classList.add("dragging");
    canvas.focus();
    pinch = null;
  });
  canvas.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p) return;
    const dx = e.clientX - p.x, dy = e.clientY - p.y;
    p.x = e.clientX; p.y = e.clientY;
    if (pointers.size >= 2) {
      const [a, b] = [...pointers.values()];
      const d = Math.hypot(a.x - b.x, a.y - b.y), mx = (a.x + b.x) / 2, my = (a.y + b.y) / 2;
      if (pinch) {
        if (d > 0 && pinch.d > 0) cam.zoom = Math.max(0.05, Math.min(20, cam.zoom * pinch.d / d));
        cam.pan[0] -= (mx - pinch.mx) * PAN_PER_PX * cam.zoom;
        cam.pan[1] += (my - pinch.my) * PAN_PER_PX * cam.zoom;
      }
      pinch = { d, mx, my };
    } else if (p.pan) {
      cam.pan[0] -= dx * PAN_PER_PX * cam.zoom;
      cam.pan[1] += dy * PAN_PER_PX * cam.zoom;
    } else {
      cam.yaw -= dx * DEG_PER_PX;
      cam.pitch += dy * DEG_PER_PX;
      clampPitch();
    }
    moved();
  });
  const up = (e) => {
    pointers.delete(e.pointerId);
    pinch = null;
    if (!pointers.size) canvas.classList.remove("dragging");
  };
  canvas.addEventListener("pointerup", up);
  canvas.addEventListener("pointercancel", up);
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    cam.zoom = Math.max(0.05, Math.min(20, cam.zoom * Math.exp(e.deltaY * 0.001)));
    moved();
  }, { passive: false });

  function reset() { Object.assign(cam, { yaw: 0, pitch: 0, zoom: 1, pan: [0, 0] }); moved(); }
  window.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLSelectElement) return;
    const k = e.key.toLowerCase();
    if (k === "a" || k === "arrowleft") cam.yaw += KEY_DEG;
    else if (k === "d" || k === "arrowright") cam.yaw -= KEY_DEG;
    else if (k === "arrowup") { cam.pitch += KEY_DEG; clampPitch(); }
    else if (k === "arrowdown") { cam.pitch -= KEY_DEG; clampPitch(); }
    else if (k === "w") cam.zoom = Math.max(0.05, cam.zoom / KEY_ZOOM);
    else if (k === "s") cam.zoom = Math.min(20, cam.zoom * KEY_ZOOM);
    else if (k === "r") { reset(); return; }
    else return;
    e.preventDefault();
    moved();
  });
  $("reset").addEventListener("click", reset);
  for (const key of ["resolution", "backend", "effect"]) {
    $(key).addEventListener("change", (e) => {
      if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ t: "set", [key]: e.target.value }));
    });
  }

  fit();
  connect();
  requestAnimationFrame(tick);
})();
