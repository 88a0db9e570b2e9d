// The scene viewer of scenelabel's HTML page: decode the embedded arrays, keep an orbit camera about
// the scene's up axis, and draw with WebGL point sprites, or with a z-buffer into 2D-canvas pixels
// where WebGL is missing. The page writer (scenelabel.eval.html) inlines this file into the page.
(function () {
"use strict";
var state = window.__sceneView = {ready: false, renderer: null, pointsDrawn: 0, pointsOnScreen: null,
                                  frames: 0, error: null, firstFrameMs: null, lastFrameMs: null};
try {
  main();
} catch (err) {
  fail(err);
}

function fail(err) {
  state.error = String(err && err.stack || err);
  console.error("scene view failed:", err);
  document.getElementById("status").textContent = "cannot draw the points: " + err;
}

function main() {
  var data = JSON.parse(document.getElementById("scene-data").textContent);
  var n = data.count, i, k;
  // The arrays were written little-endian, as every browser platform stores typed arrays.
  var q = new Uint16Array(bytes(data.positions).buffer);
  var cls = data.classBytes === 2 ? new Uint16Array(bytes(data.classIndex).buffer) : bytes(data.classIndex);
  var rgb = data.rgb ? bytes(data.rgb) : null;
  var classes = data.classes, visible = classes.map(function () { return true; });
  var lo = data.lo, hi = data.hi, basis = data.basis, centre = [0, 0, 0], diag2 = 0;
  for (k = 0; k < 3; k++) { centre[k] = (lo[k] + hi[k]) / 2; diag2 += (hi[k] - lo[k]) * (hi[k] - lo[k]); }
  var radius = Math.max(Math.sqrt(diag2) / 2, 1e-6);
  var pos = new Float32Array(3 * n);  // metres about the box centre, so float32 stays precise
  for (i = 0; i < n; i++) {
    for (k = 0; k < 3; k++) pos[3 * i + k] = lo[k] + q[3 * i + k] * (hi[k] - lo[k]) / 65535 - centre[k];
  }

  var canvas = document.getElementById("canvas"), statusLine = document.getElementById("status");
  var forced = /renderer=canvas2d/.test(location.hash);
  var renderer = forced ? null : makeWebGL(canvas);
  if (!renderer) {
    var fresh = canvas.cloneNode(false);  // a canvas that holds a WebGL context cannot give a 2D one
    canvas.parentNode.replaceChild(fresh, canvas);
    canvas = fresh;
    renderer = makeCanvas2D(canvas);
  }
  state.renderer = renderer.name;

  // The focus box about the box centre, as the positions; null: fit every point.
  var focus = data.focus ? data.focus.map(function (c) { return c.map(function (v, m) { return v - centre[m]; }); }) : null;

  var FOV = 45 * Math.PI / 180;
  var cam = {};
  function resetCamera() {
    // Look from azimuth 45, elevation 35 degrees, at the middle of the points' extent on screen, from
    // where that extent fills the view: the fitting distance counts from the point nearest the camera.
    // Only the points inside the focus box (what was labelled), when the page has one, are fitted.
    cam.az = 45 * Math.PI / 180; cam.el = 35 * Math.PI / 180; cam.target = [0, 0, 0]; cam.dist = 1;
    var a = axes(), d = [-a.f[0], -a.f[1], -a.f[2]], aspect = Math.max(canvas.clientWidth, 1) / Math.max(canvas.clientHeight, 1);
    var sLo = Infinity, sHi = -Infinity, uLo = Infinity, uHi = -Infinity, nearest = -Infinity;
    for (var j = 0; j < 3 * n; j += 3) {
      var x = pos[j], y = pos[j + 1], z = pos[j + 2];
      if (focus && !(x >= focus[0][0] && x <= focus[1][0] && y >= focus[0][1] && y <= focus[1][1] &&
                     z >= focus[0][2] && z <= focus[1][2])) continue;
      var ps = x * a.s[0] + y * a.s[1] + z * a.s[2], pu = x * a.u[0] + y * a.u[1] + z * a.u[2];
      sLo = Math.min(sLo, ps); sHi = Math.max(sHi, ps); uLo = Math.min(uLo, pu); uHi = Math.max(uHi, pu);
      nearest = Math.max(nearest, x * d[0] + y * d[1] + z * d[2]);
    }
    if (sLo === Infinity && focus) { focus = null; resetCamera(); return; }  // no drawn point in the box
    for (var m = 0; m < 3; m++) cam.target[m] = a.s[m] * (sLo + sHi) / 2 + a.u[m] * (uLo + uHi) / 2;
    var half = Math.max((uHi - uLo) / 2, (sHi - sLo) / 2 / aspect, radius * 1e-3);
    cam.dist = 1.1 * half / Math.tan(FOV / 2) + Math.max(nearest, 0);
  }
  resetCamera();

  var mode = "class", pointSize = 2, drawCount = 0, pending = false;
  function rebuild() {
    var m = 0, j = 0;
    for (i = 0; i < n; i++) if (visible[cls[i]]) m++;
    var p = new Float32Array(3 * m), c = new Uint8Array(3 * m), scan = mode === "scan" && rgb;
    for (i = 0; i < n; i++) {
      var e = cls[i];
      if (!visible[e]) continue;
      var col = scan ? [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]] : classes[e].color;
      for (k = 0; k < 3; k++) { p[3 * j + k] = pos[3 * i + k]; c[3 * j + k] = col[k]; }
      j++;
    }
    renderer.upload(p, c, m);
    drawCount = m;
    state.pointsDrawn = m;
    requestDraw();
  }

  function axes() {  // camera position, right and screen-up vectors
    var ce = Math.cos(cam.el), d = [], eye = [];
    for (k = 0; k < 3; k++) {
      d[k] = ce * Math.cos(cam.az) * basis[0][k] + ce * Math.sin(cam.az) * basis[1][k] + Math.sin(cam.el) * basis[2][k];
      eye[k] = cam.target[k] + cam.dist * d[k];
    }
    var f = [-d[0], -d[1], -d[2]], s = norm(cross(f, basis[2])), u = cross(s, f);
    return {eye: eye, f: f, s: s, u: u};
  }
  function mvp(aspect) {
    var a = axes(), e = a.eye, s = a.s, u = a.u, f = a.f;
    var view = [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0,
                -dot(s, e), -dot(u, e), dot(f, e), 1];
    var near = Math.max(cam.dist - 2 * radius, cam.dist * 0.01), far = cam.dist + 2 * radius;
    var t = 1 / Math.tan(FOV / 2);
    var proj = [t / aspect, 0, 0, 0, 0, t, 0, 0, 0, 0, (far + near) / (near - far), -1,
                0, 0, 2 * far * near / (near - far), 0];
    return mul(proj, view);
  }

  function requestDraw() {
    if (!pending) { pending = true; requestAnimationFrame(frame); }
  }
  function frame() {
    try {
      draw();
    } catch (err) {
      fail(err);
    }
  }
  function draw() {
    pending = false;
    var dpr = window.devicePixelRatio || 1;
    var w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    var start = performance.now();
    var onScreen = renderer.draw(mvp(w / h), Math.max(1, Math.round(pointSize * dpr)), w, h);
    if (onScreen !== null) state.pointsOnScreen = onScreen;
    state.lastFrameMs = performance.now() - start;
    if (state.firstFrameMs === null) state.firstFrameMs = performance.now();  // since the page began loading
    state.frames++;
    state.ready = true;
    statusLine.textContent = drawCount + " of " + data.total + " points drawn with " + renderer.name;
  }

  // Mouse: drag orbits, shift-drag or right-drag pans, the wheel zooms, a double click resets.
  var drag = null;
  canvas.addEventListener("contextmenu", function (ev) { ev.preventDefault(); });
  canvas.addEventListener("pointerdown", function (ev) {
    drag = {x: ev.clientX, y: ev.clientY, pan: ev.shiftKey || ev.button === 2};
    canvas.setPointerCapture(ev.pointerId);
    canvas.style.cursor = "grabbing";
  });
  canvas.addEventListener("pointermove", function (ev) {
    if (!drag) return;
    var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    drag.x = ev.clientX; drag.y = ev.clientY;
    if (drag.pan) {
      var a = axes(), scale = 2 * cam.dist * Math.tan(FOV / 2) / Math.max(canvas.clientHeight, 1);
      for (k = 0; k < 3; k++) cam.target[k] += (-dx * a.s[k] + dy * a.u[k]) * scale;
    } else {
      cam.az -= dx * 0.008;
      cam.el = Math.max(-1.55, Math.min(1.55, cam.el + dy * 0.008));
    }
    requestDraw();
  });
  function endDrag() { drag = null; canvas.style.cursor = "grab"; }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    cam.dist = Math.max(radius * 1e-3, Math.min(radius * 100, cam.dist * Math.exp(ev.deltaY * 0.001)));
    requestDraw();
  }, {passive: false});
  canvas.addEventListener("dblclick", function () { resetCamera(); requestDraw(); });
  window.addEventListener("resize", requestDraw);

  document.getElementById("reset").addEventListener("click", function () { resetCamera(); requestDraw(); });
  document.getElementById("size").addEventListener("input", function (ev) {
    pointSize = Number(ev.target.value); requestDraw();
  });
  var scanRadio = document.getElementById("mode-scan");
  if (!rgb) { scanRadio.disabled = true; scanRadio.parentNode.title = "the scan has no colours"; }
  document.querySelectorAll("input[name=mode]").forEach(function (el) {
    el.addEventListener("change", function () { mode = el.value; rebuild(); });
  });
  document.querySelectorAll("#legend tr").forEach(function (row) {
    row.addEventListener("click", function () {
      var e = Number(row.getAttribute("data-index"));
      visible[e] = !visible[e];
      row.classList.toggle("off", !visible[e]);
      rebuild();
    });
  });
  rebuild();
}

function makeWebGL(canvas) {
  var opts = {antialias: false, preserveDrawingBuffer: true};
  var gl = canvas.getContext("webgl2", opts) || canvas.getContext("webgl", opts);
  if (!gl) { console.warn("WebGL is unavailable; drawing with the 2D canvas"); return null; }
  var vs = "attribute vec3 position; attribute vec3 color; uniform mat4 mvp; uniform float size;" +
           "varying vec3 vColor; void main() { gl_Position = mvp * vec4(position, 1.0);" +
           "gl_PointSize = size; vColor = color; }";
  var fs = "precision mediump float; varying vec3 vColor; void main() { gl_FragColor = vec4(vColor, 1.0); }";
  var prog = gl.createProgram();
  [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]].forEach(function (pair) {
    var sh = gl.createShader(pair[0]);
    gl.shaderSource(sh, pair[1]);
    gl.compileShader(sh);
    gl.attachShader(prog, sh);
  });
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    console.warn("WebGL shaders failed (" + gl.getProgramInfoLog(prog) + "); drawing with the 2D canvas");
    return null;
  }
  var posLoc = gl.getAttribLocation(prog, "position"), colLoc = gl.getAttribLocation(prog, "color");
  var mvpLoc = gl.getUniformLocation(prog, "mvp"), sizeLoc = gl.getUniformLocation(prog, "size");
  var posBuf = gl.createBuffer(), colBuf = gl.createBuffer(), count = 0;
  var sizeRange = gl.getParameter(gl.ALIASED_POINT_SIZE_RANGE);
  return {
    name: typeof WebGL2RenderingContext !== "undefined" && gl instanceof WebGL2RenderingContext ? "webgl2" : "webgl",
    upload: function (p, c, m) {
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf); gl.bufferData(gl.ARRAY_BUFFER, p, gl.STATIC_DRAW);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf); gl.bufferData(gl.ARRAY_BUFFER, c, gl.STATIC_DRAW);
      count = m;
    },
    draw: function (matrix, size, w, h) {
      gl.viewport(0, 0, w, h);
      gl.clearColor(1, 1, 1, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.useProgram(prog);
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
      gl.enableVertexAttribArray(posLoc); gl.vertexAttribPointer(posLoc, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf);
      gl.enableVertexAttribArray(colLoc); gl.vertexAttribPointer(colLoc, 3, gl.UNSIGNED_BYTE, true, 0, 0);
      gl.uniformMatrix4fv(mvpLoc, false, new Float32Array(matrix));
      gl.uniform1f(sizeLoc, Math.min(size, sizeRange[1]));
      if (count) gl.drawArrays(gl.POINTS, 0, count);
      var err = gl.getError();
      if (err !== gl.NO_ERROR) throw new Error("WebGL error " + err);
      return null;  // the GPU does the clipping; it does not say how many points landed on screen
    }
  };
}

function makeCanvas2D(canvas) {
  var ctx = canvas.getContext("2d"), P = null, C = null, M = 0, img = null, pix = null, zbuf = null;
  if (!ctx) throw new Error("the browser gives neither a WebGL nor a 2D canvas context");
  return {
    name: "canvas2d",
    upload: function (p, c, m) { P = p; C = c; M = m; },
    draw: function (m, size, w, h) {
      if (!img || img.width !== w || img.height !== h) {
        img = ctx.createImageData(w, h); pix = new Uint32Array(img.data.buffer); zbuf = new Float32Array(w * h);
      }
      pix.fill(0xffffffff);
      zbuf.fill(Infinity);
      var half = size / 2, onScreen = 0;
      for (var i = 0; i < M; i++) {
        var x = P[3 * i], y = P[3 * i + 1], z = P[3 * i + 2];
        var cw = m[3] * x + m[7] * y + m[11] * z + m[15];
        if (cw <= 0) continue;
        var cz = (m[2] * x + m[6] * y + m[10] * z + m[14]) / cw;
        if (cz < -1 || cz > 1) continue;
        var px = Math.floor(((m[0] * x + m[4] * y + m[8] * z + m[12]) / cw + 1) * 0.5 * w - half + 0.5);
        var py = Math.floor((1 - (m[1] * x + m[5] * y + m[9] * z + m[13]) / cw) * 0.5 * h - half + 0.5);
        if (px >= w || py >= h || px + size <= 0 || py + size <= 0) continue;
        onScreen++;
        var col = (0xff000000 | (C[3 * i + 2] << 16) | (C[3 * i + 1] << 8) | C[3 * i]) >>> 0;  // RGBA bytes
        for (var dy = Math.max(0, -py); dy < size && py + dy < h; dy++) {
          var row = (py + dy) * w;
          for (var dx = Math.max(0, -px); dx < size && px + dx < w; dx++) {
            var at = row + px + dx;
            if (cz < zbuf[at]) { zbuf[at] = cz; pix[at] = col; }
          }
        }
      }
      ctx.putImageData(img, 0, 0);
      return onScreen;
    }
  };
}

function bytes(b64) {
  var s = atob(b64), out = new Uint8Array(s.length);
  for (var i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { var l = Math.sqrt(dot(a, a)) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
function mul(a, b) {  // column-major 4 x 4 product a * b
  var out = new Array(16);
  for (var c = 0; c < 4; c++) {
    for (var r = 0; r < 4; r++) {
      var v = 0;
      for (var k = 0; k < 4; k++) v += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = v;
    }
  }
  return out;
}
})();
