// The rehabpm console's pages: the therapist's view, the patient's view, the settings.
// Plain JavaScript, no library, nothing fetched from elsewhere (docs/console.md).
// Tests read window.rehabpm: frames3d (frames the 3D view drew), framesPlot (redraws of
// the live plots), lastStopClickMs (Date.now() at the last STOP), messages (live feed).
"use strict";

(function () {
  const rehabpm = (window.rehabpm = {
    frames3d: 0, framesPlot: 0, lastStopClickMs: null, messages: 0, live: null,
  });
  const csrf = document.querySelector('meta[name="csrf-token"]').content;
  const pageData = JSON.parse(document.getElementById("page-data").textContent || "{}");
  const page = document.body.dataset.page;
  const $ = (id) => document.getElementById(id);

  // -- the API ---------------------------------------------------------------------------

  // The login ended (logged out, idle, password changed): to the login page, once (it
  // says why once; a second navigation would land on it without the reason).
  let leaving = false;
  function toLogin() {
    if (leaving) return;
    leaving = true;
    window.location.assign("/login");
  }

  async function api(method, path, body) {
    const options = { method, headers: { "X-CSRF-Token": csrf }, credentials: "same-origin" };
    if (body !== undefined) {
      options.headers["Content-Type"] = "application/json";
      options.body = JSON.stringify(body);
    }
    const response = await fetch(path, options);
    let payload = null;
    try { payload = await response.json(); } catch (e) { payload = null; }
    if (response.status === 401) toLogin();
    if (!response.ok) {
      const error = new Error((payload && payload.detail) || response.statusText);
      error.status = response.status;
      error.payload = payload;  // e.g. a refused session's fit: its ranges, the fitting offered
      throw error;
    }
    return payload;
  }

  // Every page of a list (the API pages its lists: ?limit=&offset=, X-Total-Count).
  async function apiAll(path, pageSize = 500, maxPages = 20) {
    const all = [];
    for (let k = 0; k < maxPages; k += 1) {
      const sep = path.includes("?") ? "&" : "?";
      const page = await api("GET", `${path}${sep}limit=${pageSize}&offset=${all.length}`);
      all.push(...page);
      if (page.length < pageSize) break;
    }
    return all;
  }

  function text(element, value) { if (element) element.textContent = value; }
  function fmt(value, digits) {
    return value === null || value === undefined || Number.isNaN(value) ? "–" : Number(value).toFixed(digits);
  }
  // A stop reason's short form for the history: its event code (the first upper-case word
  // with an underscore, "OPERATOR_STOP"), else its first 24 characters (templates/index.html
  // makes the same, reason_code).
  function reasonCode(reason) {
    for (const word of reason.replace(/:/g, " ").split(/\s+/)) {
      const w = word.replace(/^[(),.;]+|[(),.;]+$/g, "");
      if (w.includes("_") && /[A-Z]/.test(w) && w === w.toUpperCase()) return w;
    }
    return reason.length > 25 ? `${reason.slice(0, 24)}…` : reason;
  }
  function clock(wallSeconds) {
    if (!wallSeconds) return "";
    const d = new Date(wallSeconds * 1000);
    return d.toLocaleTimeString([], { hour12: false }) + "." + String(d.getMilliseconds()).padStart(3, "0");
  }

  // -- the live feed -----------------------------------------------------------------------

  function connectLive(onMessage) {
    const scheme = window.location.protocol === "https:" ? "wss" : "ws";
    let socket = null;
    let wanted = null;
    function open() {
      socket = new WebSocket(`${scheme}://${window.location.host}/ws/live`);
      socket.onopen = () => { if (wanted !== null) socket.send(JSON.stringify({ patient: wanted })); };
      socket.onmessage = (event) => {
        const message = JSON.parse(event.data);
        rehabpm.messages += 1;
        rehabpm.live = message;
        onMessage(message);
      };
      socket.onclose = (event) => {
        // 4401: the login ended (logged out, idle, password changed): the login page says why.
        if (event.code === 4401 || leaving) { toLogin(); return; }
        setTimeout(open, 1000);
      };
    }
    open();
    return {
      selectPatient(code) {
        wanted = code || null;
        if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify({ patient: wanted }));
      },
    };
  }

  // -- the 3D view: a wireframe projected here, orbit by dragging ---------------------------

  const COLOURS = {
    base: "#5b6470", limb: "#d9822b", rpu: "#c0392b", platform: "#34495e", footplate: "#7f8c8d",
    trunk: "#c49a7a", thigh: "#e0a17a", shank: "#e0a17a", foot: "#b5775a",
  };
  const WIDTHS = { limb: 4, rpu: 5, thigh: 7, shank: 6, foot: 5, trunk: 6 };

  const VIEW_AZIMUTH = -0.9, VIEW_ELEVATION = 0.35;  // the default view (rad)
  const FIT_MARGIN = 0.08;   // the part of the canvas kept free on each side of the scene
  const FIT_SLACK_M = 0.04;  // the framed box's room beyond the scene: no refit for small motions

  // The 3D view. The camera frames a box: the segments' bounding box (m, with FIT_SLACK_M
  // around it) grown to hold every scene seen so far; a scene out of it (the leg appears
  // with the patient or moves past it) grows the box and frames it again. Dragging turns
  // the view, the wheel zooms (a factor on the framed distance), a double click resets both.
  class View3D {
    constructor(canvas) {
      this.canvas = canvas;
      this.context = canvas.getContext("2d");
      this.azimuth = VIEW_AZIMUTH;
      this.elevation = VIEW_ELEVATION;
      this.zoom = 1.0;                  // the wheel's factor on the framed distance
      this.framedDistance = 2.1;        // m, from the target (before any scene)
      this.target = [0.0, 0.0, 0.6];
      this.box = null;                  // [lo, hi] the camera frames (m, {f})
      this.scene = null;
      let dragging = null;
      canvas.addEventListener("pointerdown", (e) => { dragging = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
      canvas.addEventListener("pointerup", () => { dragging = null; });
      canvas.addEventListener("pointermove", (e) => {
        if (!dragging) return;
        this.azimuth -= (e.clientX - dragging[0]) * 0.01;
        this.elevation = Math.max(-1.4, Math.min(1.4, this.elevation + (e.clientY - dragging[1]) * 0.01));
        dragging = [e.clientX, e.clientY];
        this.draw();
      });
      canvas.addEventListener("wheel", (e) => {
        e.preventDefault();
        this.zoom = Math.max(0.25, Math.min(4, this.zoom * (e.deltaY > 0 ? 1.1 : 1 / 1.1)));
        this.draw();
      }, { passive: false });
      canvas.addEventListener("dblclick", () => {
        this.azimuth = VIEW_AZIMUTH; this.elevation = VIEW_ELEVATION; this.zoom = 1.0;
        if (this.box) this.frame();
        this.draw();
      });
    }

    get distance() { return this.framedDistance * this.zoom; }

    setScene(scene) {
      this.scene = scene;
      const box = View3D.bounds(scene.segments);
      if (box && !(this.box && View3D.holds(this.box, box))) {
        const [lo, hi] = this.box ? View3D.union(this.box, box) : box;
        this.box = [lo.map((v) => v - FIT_SLACK_M), hi.map((v) => v + FIT_SLACK_M)];
        this.frame();
      }
      this.draw();
    }

    static bounds(segments) {
      if (!segments || !segments.length) return null;
      const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
      for (const s of segments) {
        for (let k = 0; k < 6; k += 1) {
          lo[k % 3] = Math.min(lo[k % 3], s[k]); hi[k % 3] = Math.max(hi[k % 3], s[k]);
        }
      }
      return [lo, hi];
    }

    static holds(outer, inner) {
      return [0, 1, 2].every((k) => outer[0][k] <= inner[0][k] && inner[1][k] <= outer[1][k]);
    }

    static union(a, b) {
      return [[0, 1, 2].map((k) => Math.min(a[0][k], b[0][k])), [0, 1, 2].map((k) => Math.max(a[1][k], b[1][k]))];
    }

    // The camera's axes at the view's angles: right, up, forward (unit vectors in {f}).
    basis() {
      const ce = Math.cos(this.elevation), se = Math.sin(this.elevation);
      const ca = Math.cos(this.azimuth), sa = Math.sin(this.azimuth);
      const f = [-ce * ca, -ce * sa, -se];                 // forward
      const r = [f[1], -f[0], 0];                          // right = forward x up(z)
      const rn = Math.hypot(r[0], r[1]) || 1;
      r[0] /= rn; r[1] /= rn;
      const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
      return { r, u, f, scale: 0.9 * Math.min(this.canvas.width, this.canvas.height) };
    }

    // Point p (m, {f}) on the canvas (px) seen from `distance` m before `target`: [x, y, depth].
    project(p, camera = this.camera()) {
      const { eye, r, u, f, scale } = camera;
      const d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
      const x = d[0] * r[0] + d[1] * r[1] + d[2] * r[2];
      const y = d[0] * u[0] + d[1] * u[1] + d[2] * u[2];
      const z = d[0] * f[0] + d[1] * f[1] + d[2] * f[2];
      return [this.canvas.width / 2 + (scale * x) / Math.max(z, 0.05),
        this.canvas.height / 2 - (scale * y) / Math.max(z, 0.05), z];
    }

    camera(target = this.target, distance = this.distance, basis = this.basis()) {
      const f = basis.f;
      return { ...basis, eye: [target[0] - distance * f[0], target[1] - distance * f[1], target[2] - distance * f[2]] };
    }

    // Frame this.box at the view's angles: the target at the middle of the box's picture and
    // the nearest distance (m) that keeps every corner FIT_MARGIN inside the canvas' edges.
    frame() {
      const [lo, hi] = this.box, basis = this.basis(), w = this.canvas.width, h = this.canvas.height;
      const corners = [];
      for (const x of [lo[0], hi[0]]) for (const y of [lo[1], hi[1]]) for (const z of [lo[2], hi[2]]) corners.push([x, y, z]);
      const extent = (target, distance) => {
        const c = this.camera(target, distance, basis), xs = [], ys = [];
        for (const p of corners) {
          const q = this.project(p, c);
          if (q[2] < 0.05) return null;                   // behind the camera: too near
          xs.push(q[0]); ys.push(q[1]);
        }
        return [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
      };
      const fits = (target, distance) => {
        const e = extent(target, distance);
        return e !== null && e[0] >= FIT_MARGIN * w && e[1] <= (1 - FIT_MARGIN) * w &&
          e[2] >= FIT_MARGIN * h && e[3] <= (1 - FIT_MARGIN) * h;
      };
      const nearest = (target) => {
        let near = 0.1, far = 50;
        if (!fits(target, far)) return far;
        for (let k = 0; k < 40; k += 1) { const mid = 0.5 * (near + far); if (fits(target, mid)) far = mid; else near = mid; }
        return far;
      };
      let target = [0, 1, 2].map((k) => 0.5 * (lo[k] + hi[k]));
      let distance = nearest(target);
      for (let k = 0; k < 3; k += 1) {                    // centre the picture, then fit again
        const e = extent(target, distance);
        const dx = 0.5 * (e[0] + e[1]) - w / 2, dy = 0.5 * (e[2] + e[3]) - h / 2;
        const metres = distance / basis.scale;          // per pixel, at the target's depth
        target = [0, 1, 2].map((i) => target[i] + metres * (dx * basis.r[i] - dy * basis.u[i]));
        distance = nearest(target);
      }
      this.target = target;
      this.framedDistance = distance;
    }

    line(a, b, colour, width, camera) {
      const p = this.project(a, camera), q = this.project(b, camera);
      const g = this.context;
      g.strokeStyle = colour;
      g.lineWidth = width;
      g.beginPath();
      g.moveTo(p[0], p[1]);
      g.lineTo(q[0], q[1]);
      g.stroke();
    }

    draw() {
      const g = this.context, camera = this.camera();
      g.fillStyle = "#f4f6f8";
      g.fillRect(0, 0, this.canvas.width, this.canvas.height);
      for (let i = -5; i <= 5; i += 1) {                  // the floor z = 0, 0.1 m grid
        this.line([i * 0.1, -0.5, 0], [i * 0.1, 0.5, 0], "#dde2e7", 1, camera);
        this.line([-0.5, i * 0.1, 0], [0.5, i * 0.1, 0], "#dde2e7", 1, camera);
      }
      this.line([0, 0, 0], [0.15, 0, 0], "#e74c3c", 2, camera);   // {f}: x red, y green, z blue
      this.line([0, 0, 0], [0, 0.15, 0], "#27ae60", 2, camera);
      this.line([0, 0, 0], [0, 0, 0.15], "#2980b9", 2, camera);
      if (this.scene) {
        g.lineCap = "round";
        const { kinds, segments } = this.scene;
        for (let i = 0; i < segments.length; i += 1) {
          const s = segments[i];
          this.line([s[0], s[1], s[2]], [s[3], s[4], s[5]], COLOURS[kinds[i]] || "#333", WIDTHS[kinds[i]] || 2, camera);
        }
      }
      rehabpm.frames3d += 1;
    }
  }

  // -- the live plots ------------------------------------------------------------------------

  class Plot {
    constructor(canvas, { label, unit, colour, windowS = 20 }) {
      this.canvas = canvas; this.context = canvas.getContext("2d");
      this.label = label; this.unit = unit; this.colour = colour; this.windowS = windowS;
      this.t = []; this.v = [];
    }

    add(ts, vs) {
      for (let i = 0; i < ts.length; i += 1) {
        if (this.t.length && ts[i] < this.t[this.t.length - 1] - 1e-9) { this.t = []; this.v = []; }
        this.t.push(ts[i]); this.v.push(vs[i]);
      }
      const from = this.t.length ? this.t[this.t.length - 1] - this.windowS : 0;
      let k = 0;
      while (k < this.t.length && this.t[k] < from) k += 1;
      if (k) { this.t.splice(0, k); this.v.splice(0, k); }
    }

    clear() { this.t = []; this.v = []; }

    draw() {
      const g = this.context, w = this.canvas.width, h = this.canvas.height;
      const left = 56, right = 10, top = 22, bottom = 22;
      g.fillStyle = "#ffffff"; g.fillRect(0, 0, w, h);
      g.fillStyle = "#333"; g.font = "13px sans-serif";
      const last = this.v.length ? this.v[this.v.length - 1] : null;
      g.fillText(`${this.label} (${this.unit})   ${last === null ? "" : fmt(last, 1)}`, left, 15);
      const values = this.v.filter((x) => x !== null && Number.isFinite(x));
      let lo = values.length ? Math.min(...values) : 0, hi = values.length ? Math.max(...values) : 1;
      if (hi - lo < 1e-6) { lo -= 1; hi += 1; }
      const pad = 0.1 * (hi - lo); lo -= pad; hi += pad;
      const t1 = this.t.length ? this.t[this.t.length - 1] : this.windowS, t0 = Math.max(0, t1 - this.windowS);
      const span = Math.max(t1 - t0, 1);
      const X = (t) => left + ((t - t0) / span) * (w - left - right);
      const Y = (v) => top + (1 - (v - lo) / (hi - lo)) * (h - top - bottom);
      g.strokeStyle = "#ccd"; g.lineWidth = 1;
      g.strokeRect(left, top, w - left - right, h - top - bottom);
      g.fillStyle = "#666"; g.font = "11px sans-serif";
      g.fillText(fmt(hi, 1), 4, top + 10); g.fillText(fmt(lo, 1), 4, h - bottom);
      g.fillText(`${fmt(t0, 0)} s`, left, h - 6); g.fillText(`${fmt(t1, 1)} s`, w - right - 40, h - 6);
      g.strokeStyle = this.colour; g.lineWidth = 2; g.beginPath();
      let drawing = false;
      for (let i = 0; i < this.t.length; i += 1) {
        const v = this.v[i];
        if (v === null || !Number.isFinite(v)) { drawing = false; continue; }
        if (drawing) g.lineTo(X(this.t[i]), Y(v)); else g.moveTo(X(this.t[i]), Y(v));
        drawing = true;
      }
      g.stroke();
    }
  }

  // -- what every page with a run shows --------------------------------------------------------

  function describeRun(run) {
    if (!run || run.state === "idle") return "";
    const parts = [run.kind === "calibration" ? "calibration" : run.program, run.patient];
    if (run.exercise) parts.push(`${run.exercise} (${run.mode || ""})`);
    if (run.safety_mode && run.safety_mode !== "RUN") parts.push(run.safety_mode);
    if (run.result && run.result.status) parts.push(`session ${run.result.status}`);
    if (run.error) parts.push(run.error);
    return parts.filter(Boolean).join(" · ");
  }

  const ACTIVE = new Set(["starting", "running", "paused", "stopping", "between"]);

  // -- the therapist's view ----------------------------------------------------------------------

  function therapistView() {
    const view = new View3D($("robot-view"));
    const plots = {
      knee: new Plot($("knee-plot"), { label: "Knee flexion", unit: "deg", colour: "#2471a3" }),
      force: new Plot($("force-plot"), { label: "Interaction force |F| (sagittal)", unit: "N", colour: "#b03a2e" }),
      error: new Plot($("error-plot"), { label: "Tracking error max |q_ref - q|", unit: "mm", colour: "#1e8449" }),
    };
    view.draw();
    Object.values(plots).forEach((p) => p.draw());
    let lastState = null, lastEvents = "", lastRunKey = null, patients = [], programs = [];
    let lastRefusal = "", refusalShown = null;

    // The refusal of the last start (run.refusal: the program's fit to the patient) or of a
    // session the runner refused (run.result.stop_reason); hidden for any other state.
    function showRefusal(run) {
      const fit = run.state === "refused" ? run.refusal || null : null;
      const reason = run.state === "refused" ? (fit ? fit.reason : run.result && run.result.stop_reason) : null;
      const key = JSON.stringify([fit, reason]);
      if (key === lastRefusal) return;
      lastRefusal = key;
      refusalShown = fit;
      $("run-refusal").hidden = !reason;
      const list = $("run-refusal-ranges");
      list.innerHTML = "";
      for (const e of (fit ? fit.exercises : []).filter((x) => x.status !== "fits")) {
        const item = document.createElement("li");
        item.setAttribute("data-testid", "run-refusal-exercise");
        item.textContent = e.status === "outside_range"
          ? `exercise ${e.index} (${e.exercise}): prescribed ${e.asked_text} of knee flexion; ` +
            `the patient's range ${fit.knee_range_text} (${fit.range_source}); usable ${fit.usable_text}`
          : `exercise ${e.index} (${e.exercise}): ${e.reason}`;
        list.appendChild(item);
      }
      text($("run-refusal-reason"), reason || "");
      const offer = $("run-fit-offer"), fittable = !!(fit && fit.can_be_fitted);
      text(offer, fittable ? `It can be fitted: ${fit.offer}.` : fit && fit.not_fittable ? `No fitting: ${fit.not_fittable}.` : "");
      offer.hidden = !offer.textContent;
      $("session-fit").hidden = !fittable;
    }

    // The fitting the therapist accepted for the current (or last) run: what was scaled.
    function showFitted(fit) {
      const shown = fit ? `Fitted to the patient's range: ${fit.offer}.` : "";
      if ($("run-fitted").textContent !== shown) text($("run-fitted"), shown);
      $("run-fitted").hidden = !fit;
    }
    let calibration = null;

    function setError(message) { text($("run-error"), message || ""); }

    async function loadPatients(select) {
      patients = await apiAll("/api/patients");
      const chooser = $("patient-select"), keep = select || chooser.value;
      chooser.innerHTML = '<option value="">choose a patient</option>';
      for (const p of patients) {
        const option = document.createElement("option");
        option.value = p.code; option.textContent = `${p.code} (${p.base}, ${fmt(p.body_mass_kg, 0)} kg)`;
        chooser.appendChild(option);
      }
      chooser.value = keep || "";
      await patientChanged();
    }

    async function loadPrograms() {
      // One page of 100 at most (a program's JSON is 33 kB at most, about 1 kB as written):
      // a page load never fetches every program there may be.
      programs = await apiAll("/api/programs", 100, 1);
      const chooser = $("program-select");
      chooser.innerHTML = "";
      for (const p of programs) {
        const option = document.createElement("option");
        option.value = p.name; option.textContent = p.name;
        chooser.appendChild(option);
      }
      programChanged();
    }

    function programChanged() {
      const p = programs.find((x) => x.name === $("program-select").value);
      text($("program-info"), p ? `${p.description} — ${p.exercises.map((e) => `${e.exercise} (${e.mode})`).join(", ")}; robot ${p.robot}` : "");
      updateButtons();
    }

    async function patientChanged() {
      const code = $("patient-select").value;
      live.selectPatient(code);
      calibration = null;
      $("rom-accept").disabled = true;
      text($("rom-measured"), "–");
      if (!code) { text($("patient-info"), ""); drawProgress([]); updateButtons(); return; }
      const p = await api("GET", `/api/patients/${encodeURIComponent(code)}`);
      const accepted = p.calibrations.filter((c) => c.accepted).pop();
      text($("patient-info"), `${p.code}: ${p.base}, ${fmt(p.body_mass_kg, 1)} kg, ${fmt(p.height_m, 2)} m, ${p.sex}` +
        (accepted ? `; knee range ${fmt(accepted.measured_min_deg, 1)}–${fmt(accepted.measured_max_deg, 1)} deg (calibrated)` : ""));
      const latest = p.calibrations[p.calibrations.length - 1];
      if (latest) showCalibration(latest);
      drawProgress(await api("GET", `/api/patients/${encodeURIComponent(code)}/progress`));
      updateButtons();
    }

    function showCalibration(c) {
      calibration = c;
      text($("rom-measured"), `${fmt(c.measured_min_deg, 1)} – ${fmt(c.measured_max_deg, 1)} deg` + (c.accepted ? " (accepted)" : ""));
      $("rom-accept").disabled = !!c.accepted;
    }

    // The notes belong to the current run's session, else to the newest one in the history.
    let notesFor = null;
    function notesSession(id, notes) {
      if (id === null || id === undefined || id === notesFor) return;
      notesFor = id;
      text($("notes-session"), `(session ${id})`);
      $("session-notes").value = notes || "";
      $("session-notes-save").disabled = false;
      text($("session-notes-status"), "");
    }

    async function loadHistory() {
      const sessions = await api("GET", "/api/sessions?limit=200");
      if (sessions.length) {
        const newest = sessions.reduce((a, b) => (b.id > a.id ? b : a));
        notesSession(newest.id, newest.notes);
      }
      const body = $("history-body");
      body.innerHTML = "";
      for (const s of sessions) {
        const row = document.createElement("tr");
        row.setAttribute("data-testid", "history-row");
        row.dataset.sessionId = String(s.id);
        const cells = [String(s.id), s.started_at.slice(0, 16).replace("T", " "), s.patient, s.program, s.operator,
          s.status + (s.stop_reason ? `: ${reasonCode(s.stop_reason)}` : "")];
        const tds = cells.map((value) => {
          const td = document.createElement("td"); td.textContent = value; row.appendChild(td); return td;
        });
        tds[1].className = "started"; tds[1].dataset.iso = s.started_at; tds[1].title = s.started_at;
        tds[5].className = "outcome";
        if (s.stop_reason) tds[5].title = s.stop_reason;
        const td = document.createElement("td"), link = document.createElement("a");
        link.href = s.report; link.textContent = "report"; link.setAttribute("data-testid", "history-report");
        td.appendChild(link); row.appendChild(td);
        body.appendChild(row);
      }
    }

    function drawProgress(points) {
      const canvas = $("progress-plot"), g = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
      const left = 44, right = 48, top = 24, bottom = 26;
      g.fillStyle = "#fff"; g.fillRect(0, 0, w, h);
      g.fillStyle = "#333"; g.font = "13px sans-serif";
      g.fillText("Progress: knee range (deg, blue) and peak force (N, red) per session", 8, 15);
      g.strokeStyle = "#ccd"; g.strokeRect(left, top, w - left - right, h - top - bottom);
      if (!points.length) { g.fillStyle = "#888"; g.fillText("no session yet", left + 10, top + 30); return; }
      // One slot per session, each drawn at its slot's middle: half a slot from each border.
      const n = points.length, slot = (w - left - right) / n, X = (i) => left + (i + 0.5) * slot;
      // The knee bar left of the middle, the force dot right of it; a label every 32 px or more.
      const offset = Math.min(8, slot / 4), labelEvery = Math.ceil(32 / slot);
      const knees = points.flatMap((p) => [p.knee_min_deg, p.knee_max_deg]).filter(Number.isFinite);
      const forces = points.map((p) => p.force_peak_n).filter(Number.isFinite);
      // The scales' tops 10 % above the largest values: no bar or dot on the top border.
      const kLo = Math.min(0, ...knees), kHi = 1.1 * Math.max(10, ...knees), fHi = 1.1 * Math.max(10, ...forces);
      const Yk = (v) => top + (1 - (v - kLo) / (kHi - kLo)) * (h - top - bottom);
      const Yf = (v) => top + (1 - v / fHi) * (h - top - bottom);
      g.fillStyle = "#666"; g.font = "11px sans-serif";
      g.fillText(fmt(kHi, 0), 4, top + 10); g.fillText(fmt(kLo, 0), 4, h - bottom);
      g.fillText(fmt(fHi, 0), w - right + 4, top + 10);
      points.forEach((p, i) => {
        g.strokeStyle = "#2471a3"; g.lineWidth = Math.min(6, slot / 3);
        if (Number.isFinite(p.knee_min_deg) && Number.isFinite(p.knee_max_deg)) {
          g.beginPath(); g.moveTo(X(i) - offset * 0.6, Yk(p.knee_min_deg)); g.lineTo(X(i) - offset * 0.6, Yk(p.knee_max_deg)); g.stroke();
        }
        g.fillStyle = "#b03a2e";
        if (Number.isFinite(p.force_peak_n)) {
          g.beginPath(); g.arc(X(i) + offset * 0.6, Yf(p.force_peak_n), Math.min(4, slot / 5), 0, 7); g.fill();
        }
        if ((n - 1 - i) % labelEvery === 0) {                 // the last session always labelled
          g.fillStyle = "#666"; g.textAlign = "center"; g.fillText(`#${p.id}`, X(i), h - 8); g.textAlign = "left";
        }
      });
    }

    function renderEvents(events) {
      const key = JSON.stringify(events.map((e) => [e.code, e.time_s, e.wall_time_s]));
      if (key === lastEvents) return;
      lastEvents = key;
      const list = $("safety-events");
      list.innerHTML = "";
      for (const e of events) {
        const item = document.createElement("li");
        item.setAttribute("data-testid", "safety-event");
        item.dataset.code = e.code;
        item.dataset.category = String(e.stop_category);
        item.dataset.wallMs = e.wall_time_s ? String(Math.round(e.wall_time_s * 1000)) : "";
        item.className = `category-${e.stop_category}`;
        item.textContent = `${clock(e.wall_time_s)}  ${e.code} (stop category ${e.stop_category}): ${e.message}`;
        list.appendChild(item);
      }
    }

    function updateButtons() {
      const run = (rehabpm.live && rehabpm.live.run) || { state: "idle" };
      const active = ACTIVE.has(run.state), linked = active && run.state !== "starting";
      const patient = $("patient-select").value, program = $("program-select").value;
      $("session-start").disabled = active || !patient || !program;
      $("session-fit").disabled = active;
      $("rom-calibrate").disabled = active || !patient;
      $("session-pause").disabled = !linked || run.paused || run.kind !== "session";
      $("session-resume").disabled = !linked || !run.paused;
      $("session-stop").disabled = !linked;
      $("rom-accept").disabled = active || !calibration || !!calibration.accepted;
    }

    function onLive(message) {
      const run = message.run || { state: "idle" };
      // A refusal shown from the start's answer stays until the feed says "refused" too or a
      // run starts: a message sent before the refusal must not show "idle" over it.
      const stale = refusalShown !== null && run.state !== "refused" && !ACTIVE.has(run.state);
      if (!stale) {
        text($("run-state"), run.state);
        text($("run-detail"), describeRun(run));
        showRefusal(run);
      }
      showFitted(run.fit);
      if (message.scene) view.setScene(message.scene);
      const s = message.samples;
      const runKey = `${run.runner_pid || ""}`;
      if (runKey !== lastRunKey) { lastRunKey = runKey; Object.values(plots).forEach((p) => p.clear()); }
      if (s && s.t.length) {
        plots.knee.add(s.t, s.knee_deg); plots.force.add(s.t, s.force_n); plots.error.add(s.t, s.error_mm);
        Object.values(plots).forEach((p) => p.draw());
        rehabpm.framesPlot += 1;
      }
      renderEvents(message.events || []);
      if (run.kind === "session" && run.session_id) notesSession(run.session_id, "");
      if (lastState !== null && ACTIVE.has(lastState) && !ACTIVE.has(run.state)) {
        loadHistory();
        if (run.kind === "calibration" && run.result && run.result.calibration) showCalibration(run.result.calibration);
        if (run.kind === "session") patientChanged();
      }
      lastState = run.state;
      updateButtons();
    }

    const live = connectLive(onLive);

    async function act(method, path, body) {
      setError("");
      try { return await api(method, path, body); } catch (e) { setError(e.message); return null; }
    }

    function estop() {
      rehabpm.lastStopClickMs = Date.now();
      act("POST", "/api/run/estop");
    }

    $("estop").addEventListener("click", estop);
    document.addEventListener("keydown", (e) => {
      const typing = /^(INPUT|TEXTAREA|SELECT)$/.test((e.target && e.target.tagName) || "");
      if (e.key === "Escape" || (e.key === " " && !typing)) {
        e.preventDefault();
        if (!e.repeat) estop();
      }
    }, true);
    document.addEventListener("keyup", (e) => {
      const typing = /^(INPUT|TEXTAREA|SELECT)$/.test((e.target && e.target.tagName) || "");
      if (e.key === " " && !typing) e.preventDefault();   // no button "clicked" by the space
    }, true);

    // Start; a program that does not fit the patient is refused before any run starts (400
    // with its fit): the page shows why, with the three knee ranges, and the fitting offered.
    async function startSession(patient, program, fitToPatient) {
      setError("");
      try {
        const run = await api("POST", "/api/sessions", { patient, program, fit_to_patient: fitToPatient });
        text($("run-state"), run.state); lastState = run.state;
      } catch (error) {
        if (error.payload && error.payload.fit) {
          text($("run-state"), "refused");
          showRefusal({ state: "refused", refusal: error.payload.fit });
        } else setError(error.message);
      }
    }
    $("session-start").addEventListener("click", () => startSession($("patient-select").value, $("program-select").value, false));
    $("session-fit").addEventListener("click", () => {
      if (refusalShown) startSession(refusalShown.patient, refusalShown.program, true);
    });
    $("session-notes-save").addEventListener("click", async () => {
      if (notesFor === null) return;
      const saved = await act("POST", `/api/sessions/${notesFor}/notes`, { notes: $("session-notes").value });
      if (saved) text($("session-notes-status"), "Saved.");
    });
    $("session-pause").addEventListener("click", () => act("POST", "/api/run/pause"));
    $("session-resume").addEventListener("click", () => act("POST", "/api/run/resume"));
    $("session-stop").addEventListener("click", () => act("POST", "/api/run/stop"));
    $("rom-calibrate").addEventListener("click", async () => {
      const run = await act("POST", `/api/patients/${encodeURIComponent($("patient-select").value)}/calibrate`);
      if (run) { text($("rom-measured"), "measuring…"); lastState = run.state; calibration = null; }
    });
    $("rom-accept").addEventListener("click", async () => {
      if (!calibration) return;
      const accepted = await act("POST", `/api/calibrations/${calibration.id}/accept`);
      if (accepted) { showCalibration(accepted); patientChanged(); }
    });
    $("patient-select").addEventListener("change", () => patientChanged().catch((e) => setError(e.message)));
    $("program-select").addEventListener("change", programChanged);
    $("patient-new").addEventListener("click", () => { $("patient-form").hidden = false; $("patient-form").code.focus(); });
    $("patient-cancel").addEventListener("click", () => { $("patient-form").hidden = true; });
    $("patient-form").addEventListener("submit", async (e) => {
      e.preventDefault();
      const form = e.target, number = (x) => (x.value === "" ? null : Number(x.value));
      text($("patient-error"), "");
      try {
        const p = await api("POST", "/api/patients", {
          code: form.code.value.trim(), base: form.base.value, body_mass_kg: number(form.body_mass_kg),
          height_m: number(form.height_m), sex: form.sex.value || null, consent: form.consent.checked,
        });
        form.reset(); form.hidden = true;
        await loadPatients(p.code);
      } catch (error) { text($("patient-error"), error.message); }
    });
    // The history came with the page; it is loaded again when a run ends.
    Promise.all([loadPrograms(), loadPatients(), loadHistory()]).catch((e) => setError(e.message));
  }

  // -- the patient's view -------------------------------------------------------------------------

  function patientView() {
    function bar(id, value, top) {
      const element = $(id);
      element.style.height = `${value === null ? 0 : Math.max(0, Math.min(100, (100 * value) / top))}%`;
      element.dataset.value = value === null ? "" : String(value);
    }
    connectLive((message) => {
      const run = message.run || { state: "idle" };
      text($("run-state"), run.state);
      text($("run-detail"), describeRun(run));
      const effort = message.effort || { actual: null, target: null, unit: "N" };
      const actual = effort.actual === null || effort.actual === undefined ? null : Math.abs(effort.actual);
      const target = effort.target === null || effort.target === undefined ? null : effort.target;
      const top = Math.max(10, 1.25 * (target || 0), 1.1 * (actual || 0));
      bar("effort-target", target, top);
      bar("effort-actual", actual, top);
      text($("effort-target-value"), target === null ? "no effort asked" : `${fmt(target, 0)} ${effort.unit}`);
      text($("effort-actual-value"), actual === null ? "–" : `${fmt(actual, 0)} ${effort.unit}`);
      text($("knee-value"), message.knee_deg === undefined || message.knee_deg === null ? "–" : `${fmt(message.knee_deg, 0)}°`);
      rehabpm.framesPlot += 1;
    });
  }

  // -- the password -------------------------------------------------------------------------------

  function passwordView() {
    $("password-form").addEventListener("submit", async (e) => {
      e.preventDefault();
      const status = $("password-status");
      status.classList.remove("error");
      try {
        await api("POST", "/api/account/password", { current: e.target.current.value, new: e.target.new.value });
        text(status, "Changed."); e.target.reset();
        $("password-continue").hidden = false;
      } catch (error) { status.classList.add("error"); text(status, error.message); }
    });
  }

  // -- the engineer's settings --------------------------------------------------------------------

  function settingsView() {
    const form = $("settings-form");
    async function load() {
      const s = await api("GET", "/api/settings");
      form.robot.value = s.robot || "";
      form.seed.value = s.seed;
      form.realtime.checked = !!s.realtime;
      form.force_limit_scale.value = s.force_limit_scale;
    }
    async function loadAccounts() {
      const body = $("accounts-body"), list = await apiAll("/api/accounts");
      body.innerHTML = "";
      for (const a of list) {
        const row = document.createElement("tr");
        row.setAttribute("data-testid", "account-row");
        row.dataset.username = a.username;
        const logins = a.locked_until ? `locked until ${new Date(a.locked_until).toLocaleTimeString([], { hour12: false })} (${a.failed_logins} failed)`
          : (a.failed_logins ? `${a.failed_logins} failed` : "");
        for (const value of [a.username, a.role, a.active ? "yes" : "no", a.must_change_password ? "not yet changed" : "", logins]) {
          const td = document.createElement("td"); td.textContent = value; row.appendChild(td);
        }
        row.lastChild.setAttribute("data-testid", "account-logins");
        if (a.failed_logins) {
          const unlock = document.createElement("button");
          unlock.type = "button"; unlock.textContent = "Unlock"; unlock.setAttribute("data-testid", "account-unlock");
          unlock.addEventListener("click", async () => {
            try {
              await api("POST", `/api/accounts/${encodeURIComponent(a.username)}/unlock`);
              text($("account-status"), `Unlocked ${a.username}.`);
              await loadAccounts();
            } catch (error) { text($("account-status"), error.message); }
          });
          row.lastChild.appendChild(document.createTextNode(" "));
          row.lastChild.appendChild(unlock);
        }
        body.appendChild(row);
      }
    }
    form.addEventListener("submit", async (e) => {
      e.preventDefault();
      text($("settings-status"), "");
      try {
        await api("POST", "/api/settings", {
          robot: form.robot.value || null, seed: Number(form.seed.value), realtime: form.realtime.checked,
          force_limit_scale: Number(form.force_limit_scale.value),
        });
        await load();
        text($("settings-status"), "Saved.");
      } catch (error) { text($("settings-status"), error.message); }
    });
    $("account-form").addEventListener("submit", async (e) => {
      e.preventDefault();
      try {
        const made = await api("POST", "/api/accounts", { username: e.target.username.value, role: e.target.role.value });
        text($("account-status"), `Created ${made.username} (${made.role}); one-time password: ${made.password}`);
        e.target.reset();
        await loadAccounts();
      } catch (error) { text($("account-status"), error.message); }
    });
    load().catch((e) => text($("settings-status"), e.message));
    loadAccounts().catch((e) => text($("account-status"), e.message));
  }

  if (page === "therapist") therapistView();
  else if (page === "patient") patientView();
  else if (page === "settings") settingsView();
  else if (page === "password") passwordView();
})();
