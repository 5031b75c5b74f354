// A small point-cloud viewer on a 2D canvas (no WebGL, no library): orbit, pan and zoom around the
// object, z-buffered square splats. Points are in the query camera frame (mm, OpenCV: x right, y down,
// z forward); the start view is the query camera's own, so it matches the query image.
"use strict";

class CloudViewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.layers = [];  // {points: Float32Array (3N, mm), colors: Uint8Array (3N) | null, color: [r,g,b], visible, size (px), bias (mm)}
    this.centre = [0, 0, 0];
    this.reset();
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey}; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.pan || e.shiftKey) {
        const s = this.distance / this.focal();
        this.pan[0] -= dx * s; this.pan[1] -= dy * s;
      } else {
        this.yaw += dx * 0.01;
        this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch - dy * 0.01));
      }
      this.draw();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.distance *= Math.exp(e.deltaY * 0.001);
      this.draw();
    }, {passive: false});
    canvas.addEventListener("dblclick", () => { this.reset(); this.draw(); });
  }

  reset() {
    this.yaw = 0; this.pitch = 0; this.pan = [0, 0];
    this.distance = 1.8 * (Math.hypot(...this.centre) || 600);  // a step back from the query camera: the scene around the object shows
  }

  focal() { return this.canvas.width * 0.9; }

  // Centre the orbit on the given points (the objects), keep the query camera as the start view.
  setLayers(layers, focusPoints) {
    this.layers = layers;
    if (focusPoints && focusPoints.length >= 3) {
      const c = [0, 0, 0], n = focusPoints.length / 3;
      for (let i = 0; i < focusPoints.length; i += 3) { c[0] += focusPoints[i]; c[1] += focusPoints[i + 1]; c[2] += focusPoints[i + 2]; }
      this.centre = c.map((v) => v / n);
    }
    this.reset();
    this.draw();
  }

  draw() {
    const W = this.canvas.width, H = this.canvas.height, f = this.focal();
    const img = this.ctx.createImageData(W, H), px = img.data;
    const zbuf = new Float32Array(W * H).fill(Infinity);
    for (let i = 0; i < px.length; i += 4) { px[i] = 17; px[i + 1] = 17; px[i + 2] = 17; px[i + 3] = 255; }
    const cy = Math.cos(this.yaw), sy = Math.sin(this.yaw), cp = Math.cos(this.pitch), sp = Math.sin(this.pitch);
    const [c0, c1, c2] = this.centre;
    for (const layer of this.layers) {
      if (!layer.visible) continue;
      const P = layer.points, C = layer.colors, r = layer.size || 1, bias = layer.bias || 0;
      for (let i = 0; i < P.length; i += 3) {
        // rotate about the centre: yaw about the camera's y axis, then pitch about x
        const x0 = P[i] - c0, y0 = P[i + 1] - c1, z0 = P[i + 2] - c2;
        const x1 = cy * x0 + sy * z0, z1 = -sy * x0 + cy * z0;
        const y2 = cp * y0 - sp * z1, z2 = sp * y0 + cp * z1;
        const z = z2 + this.distance;
        if (z <= 1) continue;
        const zb = z - bias;  // objects win over the scene points they lie on
        const u = Math.round(W / 2 + f * (x1 - this.pan[0]) / z), v = Math.round(H / 2 + f * (y2 - this.pan[1]) / z);
        const red = C ? C[i] : layer.color[0], green = C ? C[i + 1] : layer.color[1], blue = C ? C[i + 2] : layer.color[2];
        for (let dv = 0; dv < r; dv++) {
          for (let du = 0; du < r; du++) {  // an r x r square splat
            const uu = u + du, vv = v + dv;
            if (uu >= W || vv >= H || uu < 0 || vv < 0) continue;
            const k = vv * W + uu;
            if (zb >= zbuf[k]) continue;
            zbuf[k] = zb;
            px[4 * k] = red; px[4 * k + 1] = green; px[4 * k + 2] = blue;
          }
        }
      }
    }
    this.ctx.putImageData(img, 0, 0);
  }
}

// base64 little-endian array -> typed array
function decodeArray(b64, Type) {
  const bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}
