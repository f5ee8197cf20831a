// The live view of one rig: every signal scrolling at display rate from the WebSocket, the
// min/max stream when zoomed out, the running experiment's progress and time left (and a
// link to its result when it ends, with the word that a simulated arm is put back at rest),
// an animated drawing of the arm, the rig's camera beside the plots (its resolution and rate
// the viewer's to lower, its state said in words: lost since when, booked, private), and the e-stop (also on the Escape key). When the
// connection drops it says so and greys the plots: stale data never passes for live. The
// loop's timing counters are for instructors (their meaning is on the help page).
import { get, post, esc, countdown, when, humane } from '../api.js';
import { LiveSocket } from '../ws.js';
import { Ring, chart, dispose, COLORS, LABELS } from '../plot.js';
import { warn } from './rigs.js';

const ANGLES = ['theta_t_ref', 'theta_m_ref', 'theta_m', 'theta_t', 'theta_t_est'];
const WINDOWS = { full: { label: '10 s, every sample', secs: 10, rate: 500 }, wide: { label: '60 s, min/max at 50 Hz', secs: 60, rate: 50 } };

export async function render(root, [rig], ctx) {
  root.innerHTML = `
    <h1>Live: ${esc(rig)}</h1>
    <div class="row spread">
      <div class="row">
        <span id="conn" class="status-stale" role="status" aria-live="polite">connecting…</span>
        <span id="state" class="muted"></span>
        <span id="lease" class="muted"></span>
      </div>
      <div class="estop-bar"><button id="estop" class="estop" aria-keyshortcuts="Escape" title="Emergency stop (Esc)">E-STOP (Esc)</button></div>
    </div>
    <section class="card run" id="run" aria-labelledby="run-h"><h2 id="run-h" class="sr-only">Experiment on this rig</h2>
      <p id="run-text" role="status" aria-live="polite">No experiment is running on ${esc(rig)}. Start one from <a href="/experiments/new">New experiment</a> with pacing “realtime” to watch it here.</p>
      <div id="run-bar" class="row" hidden><progress id="run-progress" max="1" value="0" aria-label="Progress of the running experiment"></progress><span id="run-left" class="muted"></span></div>
      <p id="run-note" class="muted small" hidden></p>
      <p id="faulted" class="bad small" hidden>The rig is stopped and its fault latched: nothing runs on it until an instructor clears the fault (on the Monitor).</p></section>
    <div class="row gap-y">
      <label class="inline">Window
        <select id="win">${Object.entries(WINDOWS).map(([k, w]) => `<option value="${k}">${w.label}</option>`).join('')}</select></label>
      <span id="timing" class="muted"></span>
      <span id="private" class="warn"></span>
    </div>
    <div class="live-layout" id="layout">
      <div class="plots"><div id="p-angles" class="plot"></div><div id="p-gamma" class="plot"></div><div id="p-volt" class="plot"></div></div>
      <div class="card"><section id="cam-card" aria-labelledby="cam-h" hidden><h2 id="cam-h">Camera</h2>
        <img id="cam" class="camera" alt="Live video of the arm on ${esc(rig)}" width="640" height="480">
        <p id="cam-state" class="muted small" role="status" aria-live="polite"></p>
        <label class="inline small">Video <select id="cam-q"></select></label></section>
        <h2>The arm</h2><canvas id="arm" class="arm" width="320" height="320" role="img" aria-label="Drawing of the arm: hub angle and link bending"></canvas>
        <p class="muted small">Hub at θm; the link bends along its first mode shape, scaled by θt − θm (drawn ×10); dashed: θt ref.</p>
        <h2>Events</h2><ul id="events" class="small events"></ul></div>
    </div>`;
  const $ = (s) => root.querySelector(s);
  let mode = 'full';
  let ring, charts = [];
  // What the page has drawn, for the tests and the soak bench: lag = time from the newest
  // sample's arrival to the frame that drew it, in a 1 ms histogram (bounded memory).
  const stats = { received: 0, frames: 0, newestArrival: 0, newestTick: -1, drawnTick: -1, firstDraw: null, lagHist: new Uint32Array(1001), draws: 0 };
  window.__live = stats;
  let dirty = false, last = null;
  // Time on the plots: seconds since the experiment on the rig started (0 at its first
  // sample), or, before any, since this page began receiving; a new experiment starts the
  // plots afresh at 0.
  let t0 = null;
  const since = (tick, experiment, seq) => {
    if (experiment != null && experiment !== stats.experiment) {
      // The sample's index in its record places the start, also when the page opened late.
      stats.experiment = experiment; t0 = tick - (seq ?? 0); build(`t since #${experiment} started (s)`);
    }
    if (t0 === null) t0 = tick;
    return (tick - t0) * 0.002;
  };

  const build = (xlabel = stats.experiment ? `t since #${stats.experiment} started (s)` : 't since this page opened (s)') => {
    charts.forEach(dispose);
    const w = WINDOWS[mode];
    const cap = w.secs * w.rate;
    const o = (ylabel, height) => ({ xlabel, ylabel, span: w.secs, ...(height ? { height } : {}) });
    if (mode === 'full') {
      ring = new Ring(['x', ...ANGLES, 'gamma_c', 'voltage'], cap);
      charts = [
        chart($('#p-angles'), 'Angles (rad)', ANGLES.map((s) => ({ label: LABELS[s], color: COLORS[s] })), o('rad')),
        chart($('#p-gamma'), 'Coupling torque', [{ label: LABELS.gamma_c, color: COLORS.gamma_c }], o('Γc (N m)', 150)),
        chart($('#p-volt'), 'Motor voltage', [{ label: LABELS.voltage, color: COLORS.voltage }], o('V (V)', 150)),
      ];
    } else {
      const mm = (s) => [`${s}_min`, `${s}_max`];
      ring = new Ring(['x', ...ANGLES.flatMap(mm), ...mm('gamma_c'), ...mm('voltage')], cap);
      const env = (s) => [{ label: LABELS[s] + ' min', color: COLORS[s], dash: [4, 3] }, { label: LABELS[s] + ' max', color: COLORS[s] }];
      charts = [
        chart($('#p-angles'), 'Angles (rad), min/max per 20 ms', ANGLES.flatMap(env), o('rad')),
        chart($('#p-gamma'), 'Coupling torque, min/max', env('gamma_c'), o('Γc (N m)', 150)),
        chart($('#p-volt'), 'Motor voltage, min/max', env('voltage'), o('V (V)', 150)),
      ];
    }
    stats.xlabel = xlabel;
    stats.charts = charts;
  };
  build();

  const onMessage = (v) => {
    if (v.type === 'samples' && v.stream === 'full' && mode === 'full') {
      for (const s of v.samples) {
        ring.push([since(s.tick, s.experiment, s.seq), ...ANGLES.map((k) => s[k] ?? NaN), s.gamma_c, s.voltage]);
        last = s; stats.newestTick = s.tick;
      }
      stats.received += v.samples.length; stats.frames++; stats.newestArrival = performance.now(); dirty = true;
      $('#private').textContent = '';
    } else if (v.type === 'samples' && v.stream === 'decimated' && mode === 'wide') {
      for (const w of v.windows) {
        ring.push([since(w.tick, w.experiment, w.seq), ...ANGLES.flatMap((k) => [w.min[k] ?? NaN, w.max[k] ?? NaN]),
          w.min.gamma_c, w.max.gamma_c, w.min.voltage, w.max.voltage]);
        last = { theta_m: w.max.theta_m, theta_t: w.max.theta_t, theta_t_ref: w.max.theta_t_ref };
        stats.newestTick = w.tick;
      }
      stats.frames++; stats.newestArrival = performance.now(); dirty = true;
      $('#private').textContent = '';
    } else if (v.type === 'hidden') {
      $('#private').textContent = 'Another user\'s experiment is running: its samples are private.';
    } else if (v.type === 'event' && v.experiment != null && ['started', 'progress', 'finished'].includes(v.event)) {
      progress(v);
    }
    if (v.type === 'event' && v.event !== 'progress') {
      const li = document.createElement('li');
      li.textContent = `${when(v.at, { hour: '2-digit', minute: '2-digit', second: '2-digit', timeZoneName: 'short' })} ${v.event}${v.experiment ? ' #' + v.experiment : ''}${v.status ? ': ' + v.status : ''}`;
      const ul = $('#events'); ul.prepend(li); while (ul.children.length > 12) ul.lastChild.remove();
      if (v.event === 'booking-ending') ctx.banner(`Your slot ends in ${Math.round(v.detail.seconds_left)} s.`, v.detail.warning_s <= 60);
    } else if (v.type === 'lag') {
      stats.lagNotices = (stats.lagNotices || 0) + 1;
    }
  };
  // The experiment on the rig: progress and time left while it runs (from its events, once
  // a second), then its outcome with a link to the result.
  let backend = null;
  const progress = (v) => {
    const id = v.experiment;
    const text = $('#run-text'), bar = $('#run-bar'), note = $('#run-note');
    if (v.event === 'finished') {
      bar.hidden = true;
      const ok = v.status === 'succeeded';
      text.innerHTML = `Experiment #${id} <strong class="${ok ? 'ok' : 'bad'}">${esc(v.status)}</strong>${v.detail && v.detail.error ? ` (${esc(humane(v.detail.error))})` : ''}. <a href="/experiments/${id}">See its result</a> (metrics, every signal, downloads).`;
      note.hidden = false;
      note.textContent = backend === 'hardware'
        ? 'The arm stays where the run left it; the next run starts from there.'
        : 'Reset to rest: after each run the simulated arm is put back at rest (0 rad), so the drawing jumps back to 0 and the next run starts from there.';
      stats.ended = id;
      return;
    }
    const p = Math.max(0, Math.min(1, v.progress ?? 0));
    const left = v.detail && v.detail.eta_s != null ? Math.max(0, Math.round(v.detail.eta_s)) : null;
    if (stats.running !== id) {
      stats.running = id;
      text.innerHTML = `Experiment <a href="/experiments/${id}">#${id}</a> is running.`;
      note.hidden = true;
    }
    bar.hidden = false;
    $('#run-progress').value = p;
    $('#run-left').textContent = `${Math.round(p * 100)} %${left != null ? `, ${left} s left` : ''}`;
    stats.progress = p;
  };
  const onState = (s) => {
    const c = $('#conn');
    c.textContent = s === 'live' ? '● live' : s === 'connecting' ? 'connecting…' : 'not live: connection lost, reconnecting';
    c.className = s === 'live' ? 'status-live' : 'status-stale';
    $('#layout').classList.toggle('stale', s !== 'live');
    if (s === 'live') { ring.clear(); dirty = true; }
  };
  const sub = () => ({ rig, rate_hz: WINDOWS[mode].rate, format: 'json', events: true });
  const sock = new LiveSocket(sub(), onMessage, onState);
  stats.sock = sock;
  $('#win').onchange = (e) => { mode = e.target.value; build(); sock.resubscribe(sub()); };

  // Drawing: once per animation frame, only when something arrived.
  const arm = $('#arm'); const g = arm.getContext('2d');
  let raf = 0;
  const frame = () => {
    raf = requestAnimationFrame(frame);
    if (!dirty) return;
    dirty = false;
    const cols = ring.ordered();
    const [x, ...ys] = cols;
    const nA = mode === 'full' ? ANGLES.length : ANGLES.length * 2;
    const k = mode === 'full' ? 1 : 2;
    charts[0].setData([x, ...ys.slice(0, nA)]);
    charts[1].setData([x, ...ys.slice(nA, nA + k)]);
    charts[2].setData([x, ...ys.slice(nA + k, nA + 2 * k)]);
    stats.drawnTick = stats.newestTick;
    stats.yFinite = charts.every((c) => Number.isFinite(c.scales.y.min) && Number.isFinite(c.scales.y.max));
    const now = performance.now();
    if (stats.firstDraw === null && ring.n > 0) stats.firstDraw = now;
    stats.lagHist[Math.min(1000, Math.round(now - stats.newestArrival))]++; stats.draws++;
    if (last) drawArm(g, arm, last);
  };
  raf = requestAnimationFrame(frame);

  // The camera: an MJPEG stream in an <img> (the browser shows each frame as it comes); the
  // stream is opened only when this viewer may see it and closed when the page goes.
  const cam = $('#cam'), camQ = $('#cam-q');
  let camWant = null, camRetry = 0;
  const camSrc = () => {
    const v = camQ.value;
    const want = v === 'off' ? '' : `/api/v1/rigs/${encodeURIComponent(rig)}/camera?scale=${v.split(':')[0]}&fps=${v.split(':')[1]}`;
    if (want === camWant) return;
    camWant = want;
    cam.hidden = !want;
    cam.src = want || '';
    if (!want) cam.removeAttribute('src');
  };
  cam.onerror = () => {
    // The stream ended (a restart, the slot changed hands): open it again shortly.
    if (!camWant) return;
    clearTimeout(camRetry);
    const w = camWant; camWant = null;
    camRetry = setTimeout(() => { if (camQ.value !== 'off') { camWant = null; cam.src = w + '&r=' + Date.now(); camWant = w; } }, 2000);
  };
  camQ.onchange = camSrc;
  const camera = (r) => {
    const c = r.camera;
    $('#cam-card').hidden = !c;
    if (!c) return;
    if (!camQ.options.length) {
      const w = c.width || 640, h = c.height || 480, f = c.fps;
      camQ.innerHTML = [[1, f], [2, Math.min(f, 10)], [4, Math.min(f, 5)]]
        .map(([s, fps]) => `<option value="${s}:${fps}">${Math.round(w / s)}×${Math.round(h / s)}, ${fps} frames/s</option>`).join('') + '<option value="off">off</option>';
      // A phone gets the half size (a quarter of the bytes) unless its user asks for more.
      if (window.matchMedia('(max-width: 800px)').matches) camQ.selectedIndex = 1;
    }
    const l = r.lease;
    const staff = ctx.me && ctx.me.role !== 'student';
    const mine = l.yours || staff;
    const st = $('#cam-state');
    if (!mine) {
      st.textContent = `The rig is ${l.state === 'maintenance' ? 'blocked for maintenance' : 'booked by another user'} until ${when(l.ends_at)}: during a slot only its holder and instructors see the camera.`;
      if (camWant) { camWant = null; cam.removeAttribute('src'); }
      cam.hidden = true;
      return;
    }
    camSrc();
    const source = { synthetic: 'drawn from the simulated arm\'s samples', mjpeg: 'MJPEG camera', rtsp: 'RTSP camera', v4l2: 'USB camera' }[c.source] || c.source;
    st.textContent = c.state === 'live' ? `● live, ${c.width}×${c.height} at up to ${c.fps} frames/s (${source})`
      : c.state === 'lost' ? `Camera lost since ${when(c.since)}: ${humane(c.detail || '')}. The gateway keeps trying; the plots are unaffected.`
      : `Connecting to the camera (${source})…`;
    st.className = c.state === 'lost' ? 'bad small' : 'muted small';
    stats.camera = c.state;
  };

  // The rig's state, lease and timing, every 2 s.
  const poll = async () => {
    try {
      const rigs = await get('/api/v1/rigs');
      const r = rigs.find((x) => x.id === rig);
      if (!r) {
        $('#conn').textContent = `no rig named “${rig}”`;
        $('#run-text').innerHTML = `There is no rig “${esc(rig)}”. <a href="/">The rigs</a>.`;
        sock.close(); clearInterval(timer);
        return;
      }
      const phase = { settling: 'settling (the move is done; recording to the end)', arming: 'arming (about to start)' }[r.state] || r.state;
      $('#state').innerHTML = `state <strong>${esc(phase)}</strong>${r.fault ? ' (' + esc(r.fault.cause) + ')' : ''} · payload ${r.mounted_payload.mass_kg} kg`;
      $('#faulted').hidden = !r.fault;
      const l = r.lease;
      $('#lease').textContent = l.state === 'walk-up' ? 'walk-up' : `${l.yours ? 'your slot' : l.state}, ${countdown(l.ends_at)} left`;
      backend = r.backend;
      // The loop's counters mean something to whoever runs the machine: instructors see them
      // (explained on the help page), students see that the loop runs.
      $('#timing').innerHTML = ctx.me && ctx.me.role !== 'student'
        ? `loop: ${r.ticks} ticks, <abbr title="ticks that started later than their 2 ms slot (a busy machine); the safety checks run on every tick all the same">${r.overruns} late (overruns)</abbr>${r.realtime_scheduling ? ', SCHED_FIFO' : ''} · <a href="/help#live">what is this?</a>`
        : `control loop running at 500 Hz`;
      camera(r);
      warn(rigs, ctx);
    } catch (e) { /* the connection badge says it */ }
  };
  poll();
  const timer = setInterval(poll, 2000);
  const estop = () => post(`/api/v1/rigs/${rig}/estop`).then(() => ctx.banner(`E-stop sent to ${rig}.`, true)).catch((e) => ctx.banner(e.message, true));
  $('#estop').onclick = estop;
  // Escape stops the arm from anywhere on the page but inside a field or list, where it
  // closes the list (the button is always one Tab away).
  const key = (e) => {
    if (e.key !== 'Escape' || e.target.closest('select, input, textarea')) return;
    e.preventDefault(); estop();
  };
  document.addEventListener('keydown', key);
  return () => { sock.close(); cancelAnimationFrame(raf); clearInterval(timer); clearTimeout(camRetry); camWant = null; cam.removeAttribute('src'); document.removeEventListener('keydown', key); charts.forEach(dispose); };
}

/// The first bending mode of a clamped-free link, normalised to 1 at the tip:
/// φ(x) = cosh βx − cos βx − σ (sinh βx − sin βx), βL = 1.8751, σ = 0.7341.
const B1 = 1.8751, S1 = 0.7341;
/// The bending is drawn this many times larger than it is, so a few mrad can be seen.
const BEND_SCALE = 10;
const phi = (x) => Math.cosh(B1 * x) - Math.cos(B1 * x) - S1 * (Math.sinh(B1 * x) - Math.sin(B1 * x));
const PHI_TIP = phi(1);
function modeShape(x) { return phi(x) / PHI_TIP; }

/// The hub at θm, the link bent along the first mode's shape scaled by the live deflection
/// so that the tip sits at θt, and the reference as a dashed ray.
function drawArm(g, c, s) {
  const W = c.width, H = c.height, cx = W * 0.12, cy = H / 2, L = W * 0.8;
  const css = getComputedStyle(document.documentElement);
  g.clearRect(0, 0, W, H);
  const ray = (ang, dash, color) => { g.save(); g.setLineDash(dash); g.strokeStyle = color; g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx + L * Math.cos(-ang), cy + L * Math.sin(-ang)); g.stroke(); g.restore(); };
  if (Number.isFinite(s.theta_t_ref)) ray(s.theta_t_ref, [6, 4], '#888');
  const th = s.theta_m || 0;
  const tip = Number.isFinite(s.theta_t) ? s.theta_t : (Number.isFinite(s.theta_t_est) ? s.theta_t_est : th);
  const delta = L * Math.max(-0.6, Math.min(0.6, BEND_SCALE * (tip - th)));
  g.strokeStyle = css.getPropertyValue('--accent') || '#1f5fbf'; g.lineWidth = 4; g.beginPath();
  for (let i = 0; i <= 40; i++) {
    const xi = i / 40, w = delta * modeShape(xi);
    const px = xi * L, py = -w;
    const X = cx + px * Math.cos(-th) - py * Math.sin(-th), Y = cy + px * Math.sin(-th) + py * Math.cos(-th);
    if (i === 0) g.moveTo(X, Y); else g.lineTo(X, Y);
  }
  g.stroke();
  g.fillStyle = css.getPropertyValue('--fg') || '#000';
  g.beginPath(); g.arc(cx, cy, 10, 0, 2 * Math.PI); g.fill();
}
