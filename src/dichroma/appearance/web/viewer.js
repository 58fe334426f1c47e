// dichroma viewer: relights the scanned cylinder from its estimated parameters with WebGL2.
// The colour pipeline is dichroma.appearance.render's, per pixel on the GPU:
//   XYZ = cos θi · Σ_b Rd_b W_b + specular · Σ_b W_b     (W: the illuminant's band → XYZ weights)
//   linear sRGB = M · XYZ · 2^exposure, tone curve (reinhard: the frame's largest channel is white), sRGB encoding.
// The object is ray-cast as the unit cylinder (axis y) seen by an orthographic camera, so that
// with #width=PX the page frames it exactly as `dichroma render --kind cylinder --width PX`.
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("dichroma-data").textContent);
  const canvas = document.getElementById("view");
  const message = document.getElementById("message");
  const say = (text) => { message.textContent = text; };

  // ---- decoding -------------------------------------------------------------------------
  function bytes(b64) {
    const s = atob(b64);
    const out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  const f32 = (b64) => new Float32Array(bytes(b64).buffer);
  const u16 = (b64) => new Uint16Array(bytes(b64).buffer);
  function half(h) { // IEEE half → number
    const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
    if (e === 0) return s * m * 2 ** -24;
    if (e === 31) return m ? NaN : s * Infinity;
    return s * (1 + m / 1024) * 2 ** (e - 15);
  }

  const P = data.pixels, L = data.lines, B = data.bands, LAYERS = data.layers;
  const rdHalf = u16(data.rd); // (layer, pixel, line, 4)
  const info = Object.fromEntries(Object.entries(data.info).map(([k, v]) =>
    [k, k === "status" || k === "filled" ? bytes(v) : k === "rd_sd" ? u16(v) : f32(v)]));

  // ---- the state, and the URL fragment that holds it ---------------------------------------
  const NUMBERS = ["light", "elevation", "view", "orbit", "pitch", "zoom", "exposure"];
  const state = Object.assign({}, data.defaults, { width: null });
  const illuminants = Object.assign({}, data.illuminants); // name → {weights: flat (B, 3), adapted: 3 × 3}
  function readFragment() {
    const problems = [];
    const params = new URLSearchParams(location.hash.replace(/^#/, ""));
    for (const [key, raw] of params) {
      if (NUMBERS.includes(key) || key === "width" || key === "adapt") {
        const value = Number(raw);
        if (!Number.isFinite(value) || (key === "width" && (value < 8 || value > 4096 || !Number.isInteger(value)))) {
          problems.push(`${key}=${raw} is not ${key === "width" ? "a whole number of pixels, 8 to 4096" : "a number"}`);
        } else if (key === "adapt" && value !== 0 && value !== 1) problems.push(`adapt=${raw}: use 0 or 1`);
        else state[key] = value;
      } else if (key === "illuminant") {
        const name = raw in illuminants ? raw : data.aliases[raw];
        if (name in illuminants) state.illuminant = name; else problems.push(`no illuminant ${raw} in this page`);
      } else if (key === "tone") {
        if (data.tones.includes(raw)) state.tone = raw; else problems.push(`tone=${raw}: use ${data.tones.join(", ")}`);
      } else if (key === "terms") {
        if (data.terms.includes(raw)) state.terms = raw; else problems.push(`terms=${raw}: use ${data.terms.join(", ")}`);
      } else problems.push(`#${key} is not a setting of this page`);
    }
    if (!params.has("width")) state.width = null;
    say(problems.join("; "));
  }
  function writeFragment() {
    const parts = [];
    for (const key of Object.keys(data.defaults)) {
      if (state[key] !== data.defaults[key]) parts.push(`${key}=${encodeURIComponent(state[key])}`);
    }
    if (state.width !== null) parts.push(`width=${state.width}`);
    history.replaceState(null, "", parts.length ? `#${parts.join("&")}` : location.pathname + location.search);
  }

  // ---- WebGL2 --------------------------------------------------------------------------
  const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, premultipliedAlpha: false });
  if (!gl) { say("This browser has no WebGL2: the viewer cannot draw."); return; }
  if (!gl.getExtension("EXT_color_buffer_float")) { say("This browser cannot draw into float buffers (EXT_color_buffer_float)."); return; }

  const VERTEX = `#version 300 es
  in vec2 corner; out vec2 ndc;
  void main() { ndc = corner; gl_Position = vec4(corner, 0.0, 1.0); }`;

  const SHADE = `#version 300 es
  precision highp float; precision highp int; precision highp sampler2DArray;
  in vec2 ndc; out vec4 colour;
  uniform highp sampler2DArray rd;     // (layer) × pixel × line, four bands per texel
  uniform highp sampler2D weights;     // layers × 3: the illuminant's weights, four bands per texel
  uniform highp sampler2D gloss;       // line × pixel: Rs, σ, n (−1: none), model code
  uniform highp sampler2D gloss2;      // line × pixel: the two-lobe model's Rs₂, σ₂
  uniform highp sampler2D angles;      // the turntable angles, sorted, and the line of each
  uniform int layers, nLines, nPixels;
  uniform vec3 white, right, up, toward, lightDir;
  uniform vec2 halfExtent, terms;
  uniform float viewDeg, halfHeight, heightPx, step, gain;
  uniform mat3 toRgb;
  const float PI = 3.14159265358979;
  const float COS85 = 0.08715574274765817;

  float fresnel(float n, float c) { // unpolarised, dielectric; n < 0: none (F = 1)
    if (n < 0.0) return 1.0;
    float g2 = n * n + c * c - 1.0;
    if (g2 <= 0.0) return 1.0;
    float g = sqrt(g2);
    float a = (g - c) / (g + c), b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0);
    return 0.5 * a * a * (1.0 + b * b);
  }
  float erfcx(float x) { // erfc for x ≥ 0 (Abramowitz & Stegun 7.1.26)
    float t = 1.0 / (1.0 + 0.3275911 * x);
    return t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))) * exp(-x * x);
  }
  float tan2(float c) { return max(1.0 - c * c, 0.0) / (c * c); }
  float g1Beckmann(float c, float m) {
    float t = sqrt(tan2(c));
    if (t == 0.0) return 1.0;
    float a = 1.0 / (m * t);
    return 1.0 / (1.0 + (-0.5 * erfcx(a) + exp(-a * a) / (2.0 * a * sqrt(PI))));
  }
  float g1Ggx(float c, float a) { return 2.0 / (1.0 + sqrt(1.0 + a * a * tan2(c))); }
  float gaussian(float cosAlpha, float sigma) {
    float alpha = degrees(acos(clamp(cosAlpha, -1.0, 1.0)));
    return exp(-(alpha / sigma) * (alpha / sigma));
  }
  // The specular term of dichroma.models.reflection.reproduce, from the cosines.
  float specular(vec4 g, vec4 g2, float ci, float cr, float ch, float cd) {
    int model = int(g.w + 0.5);
    float rs = g.x, sigma = g.y, n = g.z;
    if (ci <= 0.0 || cr <= COS85 || rs <= 0.0) return 0.0;
    if (model == 2 || model == 3) { // microfacet (Beckmann) or GGX, m = radians(σ); F at θd
      float m = radians(sigma), t2 = tan2(ch), c4 = ch * ch * ch * ch, d, shadow;
      if (model == 2) {
        d = exp(-t2 / (m * m)) / (PI * m * m * c4);
        shadow = g1Beckmann(ci, m) * g1Beckmann(cr, m);
      } else {
        d = m * m / (PI * c4 * (m * m + t2) * (m * m + t2));
        shadow = g1Ggx(ci, m) * g1Ggx(cr, m);
      }
      float value = PI * fresnel(n, cd) * d * shadow / (4.0 * cr);
      return (ch > 0.0 && !isnan(value) && !isinf(value)) ? value : 0.0;
    }
    if (model == 1 || model == 4 || model == 5) { // Gaussian lobe, F(n, θi)
      float f = fresnel(n, ci);
      float value = rs * f * gaussian(ch, sigma) / cr;
      if (model == 5 && g2.x > 0.0) value += g2.x * f * gaussian(ch, g2.y) / cr;
      return value;
    }
    return 0.0;
  }
  int nearestLine(float az, out bool seen) { // render.cylinder's argmin over the turntable angles
    int lo = 0, hi = nLines; // first sorted angle ≥ az
    while (lo < hi) { int mid = (lo + hi) / 2; if (texelFetch(angles, ivec2(mid, 0), 0).r < az) lo = mid + 1; else hi = mid; }
    int a = (lo + nLines - 1) % nLines, b = lo % nLines;
    float da = abs(mod(az - texelFetch(angles, ivec2(a, 0), 0).r + 180.0, 360.0) - 180.0);
    float db = abs(mod(az - texelFetch(angles, ivec2(b, 0), 0).r + 180.0, 360.0) - 180.0);
    int k = db < da ? b : a;
    seen = min(da, db) <= step / 2.0 + 1e-4;
    return int(texelFetch(angles, ivec2(k, 1), 0).r + 0.5);
  }
  void main() {
    vec3 origin = 4.0 * toward + right * ndc.x * halfExtent.x + up * ndc.y * halfExtent.y;
    vec3 dir = -toward;
    float a = dir.x * dir.x + dir.z * dir.z, b = 2.0 * (origin.x * dir.x + origin.z * dir.z);
    float c = origin.x * origin.x + origin.z * origin.z - 1.0, disc = b * b - 4.0 * a * c;
    if (a < 1e-8 || disc < 0.0) { colour = vec4(0.0); return; }
    vec3 p = origin + dir * ((-b - sqrt(disc)) / (2.0 * a));
    if (abs(p.y) > halfHeight) { colour = vec4(0.0); return; }
    vec3 normal = normalize(vec3(p.x, 0.0, p.z));
    float az = mod(viewDeg + degrees(atan(p.x, p.z)), 360.0);
    bool seen;
    int line = nearestLine(az, seen);
    float t = (p.y + halfHeight) / (2.0 * halfHeight) - 0.5 / heightPx; // render samples a row at its lower edge
    int pixel = clamp(int(floor(t * float(nPixels) + 0.5 / heightPx)), 0, nPixels - 1);
    vec3 xyzD = vec3(0.0);
    for (int k = 0; k < layers; k++) {
      vec4 r = texelFetch(rd, ivec3(line, pixel, k), 0);
      xyzD += vec3(dot(r, texelFetch(weights, ivec2(k, 0), 0)), dot(r, texelFetch(weights, ivec2(k, 1), 0)),
                   dot(r, texelFetch(weights, ivec2(k, 2), 0)));
    }
    float ci = dot(normal, lightDir), cr = dot(normal, toward);
    vec3 h = normalize(lightDir + toward);
    float diffuse = (seen && ci > 0.0) ? ci : 0.0;
    float spec = seen ? specular(texelFetch(gloss, ivec2(line, pixel), 0), texelFetch(gloss2, ivec2(line, pixel), 0),
                                 ci, cr, dot(normal, h), dot(lightDir, h)) : 0.0;
    vec3 xyz = terms.x * diffuse * xyzD + terms.y * spec * white;
    colour = vec4(toRgb * xyz * gain, 1.0);
  }`;

  const REDUCE = `#version 300 es
  precision highp float; precision highp int;
  uniform highp sampler2D source; uniform ivec2 size; out vec4 colour;
  void main() { // the largest channel (≥ 0) over a 4 × 4 block
    ivec2 base = ivec2(gl_FragCoord.xy) * 4; float m = 0.0;
    for (int j = 0; j < 4; j++) for (int i = 0; i < 4; i++) {
      ivec2 q = base + ivec2(i, j);
      if (q.x < size.x && q.y < size.y) { vec3 v = texelFetch(source, q, 0).rgb; m = max(m, max(v.r, max(v.g, v.b))); }
    }
    colour = vec4(m, 0.0, 0.0, 1.0);
  }`;

  const DISPLAY = `#version 300 es
  precision highp float; precision highp int;
  uniform highp sampler2D linear, top; uniform int tone; uniform vec3 background; out vec4 colour;
  float encode(float v) { return v <= 0.0031308 ? 12.92 * v : 1.055 * pow(v, 1.0 / 2.4) - 0.055; }
  void main() {
    vec4 v = texelFetch(linear, ivec2(gl_FragCoord.xy), 0);
    if (v.a == 0.0) { colour = vec4(background, 1.0); return; }
    vec3 rgb = v.rgb;
    if (tone == 0) rgb = clamp(rgb, 0.0, 1.0);             // clip
    else if (tone == 1) {                                  // extended Reinhard on the largest channel
      rgb = max(rgb, 0.0);
      float m = max(rgb.r, max(rgb.g, rgb.b)), w = max(texelFetch(top, ivec2(0, 0), 0).r, 1.0);
      float mapped = min(m * (1.0 + m / (w * w)) / (1.0 + m), 1.0);
      rgb = m > 0.0 ? rgb * (mapped / m) : vec3(0.0);
    }
    colour = vec4(clamp(vec3(encode(rgb.r), encode(rgb.g), encode(rgb.b)), 0.0, 1.0), 1.0);
  }`;

  function program(fragment) {
    const make = (type, source) => {
      const s = gl.createShader(type); gl.shaderSource(s, source); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const p = gl.createProgram();
    gl.attachShader(p, make(gl.VERTEX_SHADER, VERTEX)); gl.attachShader(p, make(gl.FRAGMENT_SHADER, fragment));
    gl.bindAttribLocation(p, 0, "corner"); gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    const uniforms = {};
    for (let i = 0; i < gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS); i++) {
      const name = gl.getActiveUniform(p, i).name; uniforms[name] = gl.getUniformLocation(p, name);
    }
    return { p, u: uniforms };
  }
  const shade = program(SHADE), reduce = program(REDUCE), display = program(DISPLAY);
  const quad = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, quad);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0); gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);

  function texture2d(width, height, format, type, pixels, internal) {
    const t = gl.createTexture(); gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texImage2D(gl.TEXTURE_2D, 0, internal, width, height, 0, format, type, pixels);
    for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.NEAREST], [gl.TEXTURE_MAG_FILTER, gl.NEAREST],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
    return t;
  }
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  const rdTexture = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D_ARRAY, rdTexture);
  gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGBA16F, L, P, LAYERS, 0, gl.RGBA, gl.HALF_FLOAT, rdHalf);
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  const glossTexture = texture2d(L, P, gl.RGBA, gl.FLOAT, f32(data.gloss), gl.RGBA32F);
  const gloss2Texture = texture2d(L, P, gl.RGBA, gl.FLOAT, f32(data.gloss2), gl.RGBA32F);
  const angleRows = new Float32Array(2 * L);
  data.angles.forEach((a, i) => { angleRows[i] = a; angleRows[L + i] = data.angle_lines[i]; });
  const angleTexture = texture2d(L, 2, gl.RED, gl.FLOAT, angleRows, gl.R32F);
  let weightTexture = null, whiteXyz = [0, 0, 0], toRgb = data.xyz_to_rgb;

  function useIlluminant(name) {
    const w = illuminants[name].weights;
    toRgb = state.adapt ? illuminants[name].adapted : data.xyz_to_rgb;
    const rows = new Float32Array(LAYERS * 4 * 3); // (3, layers·4): X, Y and Z weights of every band
    for (let b = 0; b < B; b++) for (let c = 0; c < 3; c++) rows[c * LAYERS * 4 + b] = w[3 * b + c];
    whiteXyz = [0, 1, 2].map((c) => { let s = 0; for (let b = 0; b < B; b++) s += w[3 * b + c]; return s; });
    if (weightTexture) gl.deleteTexture(weightTexture);
    weightTexture = texture2d(LAYERS, 3, gl.RGBA, gl.FLOAT, rows, gl.RGBA32F);
  }

  // ---- framing ------------------------------------------------------------------------
  // render.cylinder_height: the diameter spans lines/π texels, the height keeps that aspect within 8 px and 2 widths.
  const cylinderHeight = (width) => Math.trunc(Math.min(2 * width, Math.max(8, Math.round(P * width / Math.max(L / Math.PI, 1e-9)))));
  const rad = (d) => d * Math.PI / 180;
  function camera() {
    const o = rad(state.orbit), p = rad(state.pitch);
    const toward = [Math.sin(o) * Math.cos(p), Math.sin(p), Math.cos(o) * Math.cos(p)];
    let right = [toward[2], 0, -toward[0]]; // (−toward) × (0, 1, 0), normalised
    const r = Math.hypot(right[0], right[2]) || 1; right = [right[0] / r, 0, right[2] / r];
    const f = toward.map((v) => -v); // up = right × (−toward)
    const up = [right[1] * f[2] - right[2] * f[1], right[2] * f[0] - right[0] * f[2], right[0] * f[1] - right[1] * f[0]];
    const e = rad(state.elevation), l = rad(state.light);
    return { toward, right, up, light: [Math.cos(e) * Math.sin(l), Math.sin(e), Math.cos(e) * Math.cos(l)] };
  }
  function frame() { // canvas size, the object's half height, and the view's half extent
    const bare = state.width !== null;
    const width = bare ? state.width : Math.min(900, Math.max(320, window.innerWidth - 420));
    const reference = bare ? state.width : 360;
    const halfHeight = cylinderHeight(reference) / reference; // the cylinder's radius is 1
    const fits = Math.max(320, window.innerHeight - 40); // the interactive canvas fits the window's height
    const height = bare ? cylinderHeight(width) : Math.round(Math.min(fits, width * Math.min(1.6, Math.max(0.75, halfHeight))));
    const aspect = width / height;
    let extent = [1, halfHeight];
    if (!bare) {
      const h = 1.08 * Math.max(halfHeight, 1 / aspect) / state.zoom;
      extent = [h * aspect, h];
    }
    return { width, height, halfHeight, heightPx: cylinderHeight(reference), extent };
  }

  // ---- drawing ------------------------------------------------------------------------
  let targets = null;
  function target(width, height) {
    const t = texture2d(width, height, gl.RGBA, gl.FLOAT, null, gl.RGBA32F);
    const fb = gl.createFramebuffer(); gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, t, 0);
    return { t, fb, width, height };
  }
  function targetsFor(width, height) {
    if (targets && targets.width === width && targets.height === height) return targets;
    if (targets) for (const s of targets.chain) { gl.deleteTexture(s.t); gl.deleteFramebuffer(s.fb); }
    const chain = [target(width, height)];
    while (chain[chain.length - 1].width > 1 || chain[chain.length - 1].height > 1) {
      const last = chain[chain.length - 1];
      chain.push(target(Math.ceil(last.width / 4), Math.ceil(last.height / 4)));
    }
    targets = { width, height, chain };
    return targets;
  }
  function bind(unit, kind, texture, location) { gl.activeTexture(gl.TEXTURE0 + unit); gl.bindTexture(kind, texture); gl.uniform1i(location, unit); }

  let lastFrameMs = null;
  function draw() {
    const f = frame(), cam = camera();
    if (canvas.width !== f.width || canvas.height !== f.height) { canvas.width = f.width; canvas.height = f.height; }
    canvas.style.width = `${f.width}px`; canvas.style.height = `${f.height}px`;
    document.body.classList.toggle("bare", state.width !== null);
    const { chain } = targetsFor(f.width, f.height);
    const started = performance.now();
    // 1: linear sRGB (times the exposure) of every pixel
    gl.bindFramebuffer(gl.FRAMEBUFFER, chain[0].fb); gl.viewport(0, 0, f.width, f.height);
    gl.useProgram(shade.p); const u = shade.u;
    bind(0, gl.TEXTURE_2D_ARRAY, rdTexture, u.rd); bind(1, gl.TEXTURE_2D, weightTexture, u.weights);
    bind(2, gl.TEXTURE_2D, glossTexture, u.gloss); bind(3, gl.TEXTURE_2D, gloss2Texture, u.gloss2);
    bind(4, gl.TEXTURE_2D, angleTexture, u.angles);
    gl.uniform1i(u.layers, LAYERS); gl.uniform1i(u.nLines, L); gl.uniform1i(u.nPixels, P);
    gl.uniform3fv(u.white, whiteXyz); gl.uniform3fv(u.right, cam.right); gl.uniform3fv(u.up, cam.up);
    gl.uniform3fv(u.toward, cam.toward); gl.uniform3fv(u.lightDir, cam.light);
    gl.uniform2fv(u.halfExtent, f.extent);
    gl.uniform2fv(u.terms, [state.terms === "specular" ? 0 : 1, state.terms === "diffuse" ? 0 : 1]);
    gl.uniform1f(u.viewDeg, state.view); gl.uniform1f(u.halfHeight, f.halfHeight); gl.uniform1f(u.heightPx, f.heightPx);
    gl.uniform1f(u.step, data.step); gl.uniform1f(u.gain, 2 ** state.exposure);
    gl.uniformMatrix3fv(u.toRgb, true, toRgb.flat()); // the rows of the matrix
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    // 2: the largest channel of the frame, by 4 × 4 blocks down to one texel (Reinhard's white)
    gl.useProgram(reduce.p);
    for (let i = 1; i < chain.length; i++) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, chain[i].fb); gl.viewport(0, 0, chain[i].width, chain[i].height);
      bind(0, gl.TEXTURE_2D, chain[i - 1].t, reduce.u.source);
      gl.uniform2i(reduce.u.size, chain[i - 1].width, chain[i - 1].height);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
    // 3: tone curve and sRGB encoding onto the canvas
    gl.bindFramebuffer(gl.FRAMEBUFFER, null); gl.viewport(0, 0, f.width, f.height);
    gl.useProgram(display.p);
    bind(0, gl.TEXTURE_2D, chain[0].t, display.u.linear); bind(1, gl.TEXTURE_2D, chain[chain.length - 1].t, display.u.top);
    gl.uniform1i(display.u.tone, data.tones.indexOf(state.tone));
    gl.uniform3fv(display.u.background, state.width !== null ? [0, 0, 0] : [0.125, 0.125, 0.125]);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    return finished(started);
  }
  function finished(started) { // resolves with the frame's time once the GPU has drawn it (a fence, not a stall)
    const sync = gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0);
    gl.flush();
    return new Promise((resolve) => {
      const poll = () => {
        if (gl.getSyncParameter(sync, gl.SYNC_STATUS) !== gl.SIGNALED) { setTimeout(poll, 0); return; }
        gl.deleteSync(sync);
        lastFrameMs = performance.now() - started; viewer.frames += 1;
        resolve(lastFrameMs);
      };
      poll();
    });
  }
  let pending = false;
  function redraw() {
    if (pending) return; pending = true;
    requestAnimationFrame(() => { pending = false; syncControls(); draw().then(() => { document.body.dataset.frames = String(viewer.frames); }); });
  }

  // ---- the point under the cursor ----------------------------------------------------------
  function pointAt(clientX, clientY) { // the (line, pixel) seen at a position in the canvas, or null
    const box = canvas.getBoundingClientRect(), f = frame(), cam = camera();
    const x = ((clientX - box.left) / box.width) * 2 - 1, y = 1 - ((clientY - box.top) / box.height) * 2;
    const o = [0, 1, 2].map((i) => 4 * cam.toward[i] + cam.right[i] * x * f.extent[0] + cam.up[i] * y * f.extent[1]);
    const d = cam.toward.map((v) => -v);
    const a = d[0] * d[0] + d[2] * d[2], b = 2 * (o[0] * d[0] + o[2] * d[2]), c = o[0] * o[0] + o[2] * o[2] - 1;
    const disc = b * b - 4 * a * c;
    if (a < 1e-8 || disc < 0) return null;
    const s = (-b - Math.sqrt(disc)) / (2 * a), p = [0, 1, 2].map((i) => o[i] + d[i] * s);
    if (Math.abs(p[1]) > f.halfHeight) return null;
    const az = (((state.view + (Math.atan2(p[0], p[2]) * 180) / Math.PI) % 360) + 360) % 360;
    let best = 0, bestD = Infinity;
    data.line_angles.forEach((angle, line) => {
      const dd = Math.abs((((az - angle + 180) % 360) + 360) % 360 - 180);
      if (dd < bestD) { bestD = dd; best = line; }
    });
    const t = (p[1] + f.halfHeight) / (2 * f.halfHeight);
    return { line: best, pixel: Math.min(P - 1, Math.max(0, Math.floor(t * P))) };
  }
  const fmt = (v, digits = 3) => (v === undefined || Number.isNaN(v) ? "—" : Number(v).toPrecision(digits));
  function showPoint(where) {
    const section = document.getElementById("point");
    if (!where) { section.hidden = true; return; }
    section.hidden = false;
    const { line, pixel } = where, k = pixel * L + line;
    document.getElementById("point-where").textContent = `line ${line}, pixel ${pixel}`;
    const rd = [], sd = [];
    for (let b = 0; b < B; b++) {
      rd.push(half(rdHalf[((Math.floor(b / 4) * P + pixel) * L + line) * 4 + (b % 4)]));
      sd.push(info.rd_sd ? half(info.rd_sd[k * B + b]) : NaN);
    }
    plotSpectrum(rd, sd);
    const g = f32(data.gloss).subarray(4 * k, 4 * k + 4);
    const rows = [["model", data.models[String(Math.round(g[3]))] || "—"]];
    const value = (name, sdName) => `${fmt(info[name] ? info[name][k] : NaN)} ± ${fmt(info[sdName] ? info[sdName][k] : NaN, 2)}`;
    rows.push(["Rs", value("rs", "rs_sd")], ["σ (degrees)", value("sigma", "sigma_sd")]);
    if (info.rs2) rows.push(["second lobe Rs₂, σ₂", `${fmt(info.rs2[k])}, ${fmt(info.sigma2[k])}`]);
    rows.push(["n (mean over the bands)", info.n ? fmt(info.n[k], 4) : "not estimated"]);
    if (info.status) {
      const counts = {};
      for (let b = 0; b < B; b++) { const s = data.statuses[info.status[k * B + b]] || "?"; counts[s] = (counts[s] || 0) + 1; }
      rows.push(["status (bands)", Object.entries(counts).map(([s, n]) => `${s} ${n}`).join(", ")]);
    }
    if (info.filled) {
      let n = 0;
      for (let b = 0; b < B; b++) n += info.filled[k * B + b];
      if (n) rows.push(["Rd drawn from neighbouring bands", `${n} (no Rd, or not converged)`]);
    }
    const table = document.getElementById("point-table");
    table.replaceChildren(...rows.map(([a, b]) => {
      const tr = document.createElement("tr");
      for (const text of [a, b]) { const td = document.createElement("td"); td.textContent = text; tr.append(td); }
      return tr;
    }));
    viewer.point = { line, pixel, rd, rows };
  }
  function plotSpectrum(rd, sd) {
    const plot = document.getElementById("spectrum-plot"), ctx = plot.getContext("2d");
    const w = plot.width, h = plot.height, left = 34, bottom = 20, wl = data.wavelength;
    const top = Math.max(0.1, ...rd.map((v, i) => v + (Number.isFinite(sd[i]) ? 2 * sd[i] : 0)).filter(Number.isFinite));
    const X = (l) => left + ((l - wl[0]) / (wl[B - 1] - wl[0] || 1)) * (w - left - 6);
    const Y = (v) => h - bottom - (v / top) * (h - bottom - 8);
    ctx.clearRect(0, 0, w, h); ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
    ctx.strokeStyle = "#999"; ctx.strokeRect(left, 8, w - left - 6, h - bottom - 8);
    ctx.fillStyle = "#555"; ctx.font = "10px sans-serif";
    ctx.fillText(`${wl[0]} nm`, left, h - 6); ctx.fillText(`${wl[B - 1]} nm`, w - 50, h - 6);
    ctx.fillText(top.toPrecision(2), 2, 14); ctx.fillText("0", 20, h - bottom);
    if (sd.some(Number.isFinite)) { // ±2 standard errors
      ctx.fillStyle = "rgba(70,110,200,0.25)"; ctx.beginPath();
      wl.forEach((l, i) => ctx.lineTo(X(l), Y(rd[i] + 2 * (sd[i] || 0))));
      for (let i = B - 1; i >= 0; i--) ctx.lineTo(X(wl[i]), Y(Math.max(0, rd[i] - 2 * (sd[i] || 0))));
      ctx.fill();
    }
    ctx.strokeStyle = "#1f4fb4"; ctx.lineWidth = 1.5; ctx.beginPath();
    wl.forEach((l, i) => ctx.lineTo(X(l), Y(rd[i]))); ctx.stroke();
    ctx.fillStyle = "#222"; ctx.fillText("Rd(λ), ±2 SE", left + 4, 20);
  }

  // ---- a dropped or chosen CSV illuminant -----------------------------------------------------
  function csvWeights(text, name) {
    const rows = [];
    for (const raw of text.split(/\r?\n/)) {
      const line = raw.replace(/#.*/, "").trim();
      if (!line) continue;
      const cells = line.split(/[,;\t ]+/).map(Number);
      if (cells.length < 2 || !cells.slice(0, 2).every(Number.isFinite)) {
        if (rows.length === 0) continue; // a header line
        throw new Error(`${name}: a line that is not two numbers (wavelength, power)`);
      }
      rows.push(cells.slice(0, 2));
    }
    rows.sort((a, b) => a[0] - b[0]);
    if (rows.length < 6) throw new Error(`${name}: fewer than 6 rows of wavelength, power`);
    const wl = data.wavelength;
    if (rows[0][0] > wl[0] + 1e-6 || rows[rows.length - 1][0] < wl[B - 1] - 1e-6)
      throw new Error(`${name}: the spectrum covers ${rows[0][0]}–${rows[rows.length - 1][0]} nm, the bands ${wl[0]}–${wl[B - 1]} nm`);
    if (!rows.some((r) => r[1] > 0)) throw new Error(`${name}: no power at any wavelength`);
    const interp = (xs, ys, x) => {
      let i = 1; while (i < xs.length - 1 && xs[i] < x) i++;
      const t = (x - xs[i - 1]) / (xs[i] - xs[i - 1]); return ys[i - 1] + t * (ys[i] - ys[i - 1]);
    };
    const sx = rows.map((r) => r[0]), sy = rows.map((r) => r[1]);
    const cmf = data.cmfs.values, start = data.cmfs.start;
    const weights = new Float64Array(3 * B);
    for (let l = Math.ceil(wl[0]); l <= Math.floor(wl[B - 1]); l++) {
      const j = l - start; if (j < 0 || 3 * j + 2 >= cmf.length) continue;
      const power = interp(sx, sy, l);
      let b = 1; while (b < B - 1 && wl[b] < l) b++; // the hat functions of bands b − 1 and b cover l
      const t = (l - wl[b - 1]) / (wl[b] - wl[b - 1]);
      for (let c = 0; c < 3; c++) {
        weights[3 * (b - 1) + c] += (1 - t) * power * cmf[3 * j + c];
        weights[3 * b + c] += t * power * cmf[3 * j + c];
      }
    }
    let y = 0; for (let b = 0; b < B; b++) y += weights[3 * b + 1];
    const white = [0, 0, 0]; // the illuminant's white on 380–780 nm, as colorimetry.illuminant_xy
    for (let l = 380; l <= 780; l++) for (let c = 0; c < 3; c++) white[c] += interp(sx, sy, l) * cmf[3 * (l - start) + c];
    const xy = [white[0] / (white[0] + white[1] + white[2]), white[1] / (white[0] + white[1] + white[2])];
    return { weights: Array.from(weights, (v) => v / y), adapted: cat02(xy) };
  }
  // colour-science's XYZ_to_sRGB(illuminant=xy): von Kries in CAT02 space from that white to D65, then sRGB.
  const CAT02 = [[0.7328, 0.4296, -0.1624], [-0.7036, 1.6975, 0.0061], [0.003, 0.0136, 0.9834]];
  const mul = (a, b) => a.map((row) => b[0].map((_, j) => row.reduce((s, v, k) => s + v * b[k][j], 0)));
  const apply = (m, v) => m.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
  function inverse(m) {
    const [[a, b, c], [d, e, f], [g, h, i]] = m, det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
    return [[e * i - f * h, c * h - b * i, b * f - c * e], [f * g - d * i, a * i - c * g, c * d - a * f],
      [d * h - e * g, b * g - a * h, a * e - b * d]].map((row) => row.map((v) => v / det));
  }
  function cat02(xy) {
    const xyz = (p) => [p[0] / p[1], 1, (1 - p[0] - p[1]) / p[1]];
    const source = apply(CAT02, xyz(xy)), target = apply(CAT02, xyz(data.d65_xy));
    const gain = [0, 1, 2].map((r) => [0, 1, 2].map((c) => (r === c ? target[r] / source[r] : 0)));
    return mul(data.xyz_to_rgb, mul(inverse(CAT02), mul(gain, CAT02)));
  }
  function addIlluminant(text, fileName) {
    let name = fileName.replace(/\.[^.]*$/, "") || "spectrum";
    if (name in data.illuminants) name += " (file)"; // a file never stands in for a built-in illuminant
    try { illuminants[name] = csvWeights(text, fileName); } catch (error) { say(error.message); return; }
    fillSelect("illuminant", Object.keys(illuminants));
    state.illuminant = name; useIlluminant(name); writeFragment(); say(""); redraw();
  }
  function readFile(file) { const r = new FileReader(); r.onload = () => addIlluminant(String(r.result), file.name); r.readAsText(file); }
  document.getElementById("spectrum").addEventListener("change", (e) => { if (e.target.files[0]) readFile(e.target.files[0]); });
  document.addEventListener("dragover", (e) => e.preventDefault());
  document.addEventListener("drop", (e) => { e.preventDefault(); if (e.dataTransfer.files[0]) readFile(e.dataTransfer.files[0]); });

  // ---- controls ------------------------------------------------------------------------
  function fillSelect(id, values) {
    const select = document.getElementById(id);
    select.replaceChildren(...values.map((v) => { const o = document.createElement("option"); o.value = v; o.textContent = v; return o; }));
  }
  fillSelect("illuminant", Object.keys(illuminants)); fillSelect("tone", data.tones); fillSelect("terms", data.terms);
  const sliders = { light: "light", elevation: "elevation", "view-angle": "view", orbit: "orbit", pitch: "pitch", zoom: "zoom", exposure: "exposure" };
  function syncControls() {
    for (const [id, key] of Object.entries(sliders)) {
      const input = document.getElementById(id); input.value = state[key];
      input.nextElementSibling.textContent = Number(state[key]).toFixed(key === "zoom" ? 2 : 1);
    }
    for (const id of ["illuminant", "tone", "terms"]) document.getElementById(id).value = state[id];
    document.getElementById("adapt").checked = state.adapt === 1;
  }
  for (const [id, key] of Object.entries(sliders)) {
    document.getElementById(id).addEventListener("input", (e) => { state[key] = Number(e.target.value); writeFragment(); redraw(); });
  }
  document.getElementById("illuminant").addEventListener("change", (e) => { state.illuminant = e.target.value; useIlluminant(state.illuminant); writeFragment(); redraw(); });
  for (const id of ["tone", "terms"]) document.getElementById(id).addEventListener("change", (e) => { state[id] = e.target.value; writeFragment(); redraw(); });
  document.getElementById("adapt").addEventListener("change", (e) => { state.adapt = e.target.checked ? 1 : 0; useIlluminant(state.illuminant); writeFragment(); redraw(); });
  window.addEventListener("hashchange", () => { readFragment(); useIlluminant(state.illuminant); redraw(); });
  window.addEventListener("resize", redraw);

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY, moved: false, mode: e.shiftKey ? "light" : e.altKey ? "viewer" : "object" }; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) < 2 && !drag.moved) return;
    drag.moved = true; drag.x = e.clientX; drag.y = e.clientY;
    const clampTo = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
    if (drag.mode === "object") state.view = ((state.view - dx * 0.5 + 540) % 360) - 180;
    else if (drag.mode === "light") { state.light = clampTo(state.light + dx * 0.5, -90, 90); state.elevation = clampTo(state.elevation - dy * 0.5, -80, 80); }
    else { state.orbit = ((state.orbit - dx * 0.5 + 540) % 360) - 180; state.pitch = clampTo(state.pitch + dy * 0.5, -80, 80); }
    writeFragment(); redraw();
  });
  canvas.addEventListener("pointerup", (e) => { if (drag && !drag.moved) showPoint(pointAt(e.clientX, e.clientY)); drag = null; });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); state.zoom = Math.min(4, Math.max(0.5, state.zoom * Math.exp(-e.deltaY * 0.001))); writeFragment(); redraw(); }, { passive: false });

  // ---- start -------------------------------------------------------------------------
  const geometry = Object.entries(data.geometry).map(([k, v]) => `${k} ${v}`).join(", ");
  document.getElementById("about").textContent =
    `${P} pixels × ${L} lines, ${B} bands ${data.wavelength[0]}–${data.wavelength[B - 1]} nm` +
    (geometry ? `; measured ${geometry}` : "") + `; ${data.software}.`;
  const viewer = {
    state, frames: 0, point: null, firstFrameMs: null,
    get frameMs() { return lastFrameMs; },
    pointAt, showPoint, draw,
    async benchmark(n) { const t = []; for (let i = 0; i < n; i++) t.push(await draw()); return t; },
  };
  window.dichromaViewer = viewer;
  readFragment();
  if (!(state.illuminant in illuminants)) state.illuminant = Object.keys(illuminants)[0];
  useIlluminant(state.illuminant);
  syncControls();
  draw().then(() => { viewer.firstFrameMs = performance.now(); document.body.dataset.ready = "1"; });
})();
