// One experiment: status (followed live until it ends), metrics, parameters, every channel
// plotted (drag to zoom, the buttons to pan, double-click to reset; the plots share one
// cursor), CSV, JSON and MCAP downloads, "run again", sharing, cancel. A run on a real rig shows its
// digital twin (the prediction dashed beside the measurement, the twin's error) and offers to
// carry on with the twin when the rig faults.
import { get, post, api, esc, fmt, clock } from '../api.js';
import { navigate } from '../app.js';
import { chart, dispose, gaps, COLORS, LABELS } from '../plot.js';

const ANGLES = ['theta_t_ref', 'theta_m_ref', 'theta_m', 'theta_t', 'theta_t_est'];
const METRICS = [
  ['settling_time_s', 'Settling time (2 %)', 's', 3], ['overshoot_pct', 'Overshoot', '%', 2],
  ['steady_state_error_m_rad', 'Steady-state error, hub', 'rad', 5], ['steady_state_error_t_rad', 'Steady-state error, tip', 'rad', 5],
  ['residual_vibration_rms_rad', 'Residual vibration (RMS)', 'rad', 6], ['peak_gamma_c_nm', 'Peak coupling torque', 'N m', 4],
  ['peak_voltage_v', 'Peak voltage', 'V', 3], ['saturated_s', 'Time in saturation', 's', 3], ['observer_error_rms_rad', 'Observer error (RMS)', 'rad', 6]];
const DONE = ['succeeded', 'failed', 'cancelled', 'aborted'];
// The digital twin's prediction: one colour of its own, dashed, over the measured signal.
const TWIN_COLOR = '#9c755f';

/// A running experiment's progress bar and time left (its duration is known in advance).
function running(e) {
  const p = Math.max(0, Math.min(1, e.progress || 0));
  const left = Math.max(0, Math.round(e.request.duration_s * (1 - p)));
  return ` <progress max="1" value="${p}" aria-label="Progress"></progress> ${Math.round(p * 100)} %${e.request.pacing === 'realtime' ? `, about ${left} s left` : ''}
    · <a href="/live/${encodeURIComponent(e.rig)}">watch it live</a>`;
}

export async function render(root, [id], ctx) {
  let e = await get(`/api/v1/experiments/${id}`);
  let alive = true, charts = [];
  const rigs = await get('/api/v1/rigs').catch(() => []);
  const hardware = rigs.some((x) => x.id === e.rig && x.backend === 'hardware');
  root.innerHTML = `
    <h1>Experiment ${esc(id)}</h1>
    <p class="row"><span id="status"></span>
      <a class="button" id="csv" download>Download CSV</a> <a class="button" id="json" download>Download JSON</a> <a class="button" id="mcap" download title="For Foxglove Studio and PlotJuggler">Download MCAP</a>
      <button id="again" class="primary">Run again</button> <button id="twin" hidden title="Run this experiment on the rig's simulated twin (it never touches the arm)">Carry on with the twin</button>
      <button id="cancel" hidden>Cancel</button>
      <a class="button" href="/compare?ids=${esc(id)}">Compare with…</a></p>
    <div class="grid">
      <section class="card"><h2>Metrics</h2><table id="metrics"></table></section>
      <section class="card" id="twin-card" hidden><h2>Digital twin</h2><table id="twin-table"></table></section>
      <section class="card"><h2>Parameters</h2><table id="params"></table></section>
      <section class="card"><h2>History</h2><ul id="history" class="small"></ul>
        <form id="share" class="row"><label class="inline">Share with <input name="user" autocomplete="off" size="10"></label><button>Share</button></form>
        <p class="small muted" id="shared"></p><p class="err" id="err" role="alert"></p></section>
    </div>
    <h2>Signals</h2>
    <p class="row small muted"><button id="left" aria-label="Pan left">◀</button><button id="right" aria-label="Pan right">▶</button>
      <button id="reset">Whole run</button> Drag across a plot to zoom in; double-click to zoom out.</p>
    <section class="card" id="video-card" hidden aria-labelledby="video-h"><h2 id="video-h">Video</h2>
      <div class="video-row"><img id="video" class="camera" alt="The rig's camera during this run" width="640" height="480">
      <div><p class="small muted" id="video-note"></p>
      <p class="row"><button id="play">▶ Play</button><input id="scrub" type="range" min="0" max="0" step="0.01" value="0" aria-label="Time in the run (s)"> <output id="vt" class="small">t = 0.00 s</output></p></div></div></section>
    <div class="plots" id="plots"><p class="muted">The samples appear when the run ends.</p></div>`;
  const $ = (s) => root.querySelector(s);
  const show = () => {
    $('#status').innerHTML = `<span class="badge st-${esc(e.status)}">${esc(e.status)}</span> ${esc(e.rig)}, by ${esc(e.owner)}${e.status === 'running' ? running(e) : ''}${e.queue_position != null ? `, queue position ${e.queue_position + 1}` : ''}${e.error ? ` <span class="bad">${esc(e.error)}</span>` : ''}`;
    // The CSV without its metadata lines, so that a spreadsheet opens it as is (the JSON and
    // MCAP carry the metadata).
    $('#csv').href = e.links.samples_csv + '&header=none'; $('#json').href = e.links.samples_json;
    $('#mcap').href = e.links.samples_json.replace('format=json', 'format=mcap');
    $('#cancel').hidden = DONE.includes(e.status);
    const m = e.metrics;
    const none = DONE.includes(e.status) ? `None: the run did not finish (${esc(e.status)}).` : 'When it ends.';
    $('#metrics').innerHTML = m ? METRICS.map(([k, l, u, d]) => `<tr><th scope="row">${l}</th><td>${m[k] == null ? '–' : fmt(m[k], d) + ' ' + u}</td></tr>`).join('') : `<tr><td class="muted">${none}</td></tr>`;
    const tw = e.twin;
    $('#twin-card').hidden = !tw;
    if (tw) {
      const er = tw.error, pm = tw.metrics;
      const trows = [['Mode', `${tw.mode}, from θm = ${fmt(tw.offset_rad, 4)} rad`], ['Ticks compared', er.samples],
        ['θm error, RMS / max', `${fmt(er.theta_m_rms_rad, 5)} / ${fmt(er.theta_m_max_rad, 5)} rad`],
        ['θt est error, RMS', `${fmt(er.theta_t_est_rms_rad, 5)} rad`], ['Γc error, RMS', `${fmt(er.gamma_c_rms_nm, 4)} N m`],
        ['Voltage error, RMS', `${fmt(er.voltage_rms_v, 3)} V`],
        ['Overshoot, predicted (Δ)', `${fmt(pm.overshoot_pct, 2)} % (${fmt(er.overshoot_delta_pct, 2)})`],
        ['Settling, predicted (Δ)', `${fmt(pm.settling_time_s, 3)} s (${fmt(er.settling_time_delta_s, 3)})`]];
      $('#twin-table').innerHTML = trows.map(([k, v]) => `<tr><th scope="row">${k}</th><td>${esc(v)}</td></tr>`).join('');
    }
    $('#twin').hidden = !(hardware && !e.request.twin && DONE.includes(e.status));
    const r = e.request, g = r.gains;
    const rows = [...(r.twin ? [['Runs on', `the digital twin of ${r.rig}`]] : []), ['Controller', r.controller], ['Plant', r.plant], ['Pacing', r.pacing], ['Payload', r.payload.mass_kg + ' kg'], ['Duration', r.duration_s + ' s'],
      ['Seed', r.seed], ['α, α̂, β', `${g.alpha}, ${g.alpha_hat}, ${g.beta} s`], ['Kc, Df', `${g.kc}, ${g.df}`], ['Kp, Kv (derived)', `${fmt(e.derived.kp, 3)}, ${fmt(e.derived.kv, 3)}`],
      ['Trajectory', Object.entries(r.trajectory).map(([k, v]) => `${k} ${v}`).join(', ')],
      ['Eq. (23)', e.stability.eq23.holds ? 'holds' : 'violated']];
    if (e.timing) rows.push(['Timing', `${e.timing.mode}, ${e.timing.ticks} ticks in ${fmt(e.timing.wall_s, 2)} s${e.timing.overruns != null ? `, ${e.timing.overruns} overruns` : ''}`]);
    $('#params').innerHTML = rows.map(([k, v]) => `<tr><th scope="row">${k}</th><td>${esc(v)}</td></tr>`).join('');
    $('#history').innerHTML = (e.status_history || []).map((h) => `<li>${clock(h.at)} ${esc(h.status)}${h.detail ? ': ' + esc(h.detail) : ''}</li>`).join('');
    $('#shared').textContent = (e.shared_with || []).length ? 'Shared with ' + e.shared_with.join(', ') : '';
    $('#share').hidden = !(ctx.me && (ctx.me.name === e.owner || ctx.me.role !== 'student'));
  };
  show();

  const plot = async () => {
    if (e.sample_count === 0) { $('#plots').innerHTML = '<p class="muted">No samples were recorded.</p>'; return; }
    const data = await get(e.links.samples_json);
    const s = data.samples, n = s.length;
    const col = (k) => gaps(Float64Array.from(s, (x) => x[k] ?? NaN));
    const t = col('t');
    $('#plots').innerHTML = '<div class="plot" id="d-angles"></div><div class="plot" id="d-gamma"></div><div class="plot" id="d-volt"></div><div class="plot" id="d-err"></div>';
    const sync = { key: 'exp' + id };
    const opts = (h) => ({ height: h, sync });
    // The tip's error as the steady-state metric has it: theta_t - theta_t_ref.
    const tipErr = new Float64Array(n); for (let i = 0; i < n; i++) tipErr[i] = (s[i].theta_t ?? s[i].theta_t_est ?? NaN) - (s[i].theta_t_ref ?? NaN);
    // The twin's prediction, dashed, where the record has one.
    const twin = s.some((x) => x.twin);
    const tcol = (k) => gaps(Float64Array.from(s, (x) => (x.twin ? x.twin[k] ?? NaN : NaN)));
    const tw = (k) => (twin ? [{ label: 'twin ' + LABELS[k], color: TWIN_COLOR, dash: [6, 4] }] : []);
    charts = [
      chart($('#d-angles'), 'Angles (rad)', [...ANGLES.map((k) => ({ label: LABELS[k], color: COLORS[k] })), ...tw('theta_m')], opts(240)),
      chart($('#d-gamma'), 'Coupling torque Γc (N m)', [{ label: LABELS.gamma_c, color: COLORS.gamma_c }, ...tw('gamma_c')], opts(160)),
      chart($('#d-volt'), 'Motor voltage (V)', [{ label: LABELS.voltage, color: COLORS.voltage }, ...tw('voltage')], opts(160)),
      chart($('#d-err'), (s[0] && s[0].theta_t == null ? 'Tip error θt est − θt ref (rad)' : 'Tip error θt − θt ref (rad)'), [{ label: 'tip error', color: '#e15759' }], opts(160)),
    ];
    const with_twin = (cols, k) => (twin ? [...cols, tcol(k)] : cols);
    charts[0].setData(with_twin([t, ...ANGLES.map(col)], 'theta_m'));
    charts[1].setData(with_twin([t, col('gamma_c')], 'gamma_c'));
    charts[2].setData(with_twin([t, col('voltage')], 'voltage'));
    charts[3].setData([t, gaps(tipErr)]);
    window.__charts = charts; // the browser test reads the axes' tick labels
    const span = () => { const x = charts[0].scales.x; return [x.min, x.max]; };
    const setX = (a, b) => { for (const c of charts) c.setScale('x', { min: a, max: b }); };
    $('#left').onclick = () => { const [a, b] = span(); const w = b - a; const na = Math.max(t[0], a - w / 2); setX(na, na + w); };
    $('#right').onclick = () => { const [a, b] = span(); const w = b - a; const nb = Math.min(t[n - 1], b + w / 2); setX(nb - w, nb); };
    $('#reset').onclick = () => setX(t[0], t[n - 1]);
    await video();
  };

  // The run's video, if its rig has a camera: the frame nearest a time, and the plots'
  // cursor at that time, so that what the arm did and what was measured line up.
  let playing = 0;
  const video = async () => {
    let v;
    try { v = await get(`/api/v1/experiments/${id}/video`); } catch { return; }
    if (!v.frames.length) return;
    const card = $('#video-card'), img = $('#video'), scrub = $('#scrub');
    card.hidden = false;
    const end = v.frames[v.frames.length - 1].t;
    scrub.max = String(end);
    $('#video-note').textContent = `${v.frames.length} frames over ${end.toFixed(1)} s (${(v.bytes / 1e6).toFixed(1)} MB), on the samples' time base. Play it, or drag the slider: the plots' cursor follows.`;
    const at = (t) => {
      let lo = 0, hi = v.frames.length - 1;
      while (lo < hi) { const m = (lo + hi + 1) >> 1; if (v.frames[m].t <= t) lo = m; else hi = m - 1; }
      return v.frames[lo];
    };
    let shown = -1;
    const show = (t) => {
      const f = at(t);
      if (f.n !== shown) { shown = f.n; img.src = `/api/v1/experiments/${id}/video/${f.n}`; }
      $('#vt').textContent = `t = ${t.toFixed(2)} s`;
      scrub.value = String(t);
      for (const c of charts) { const left = c.valToPos(t, 'x'); if (Number.isFinite(left)) c.setCursor({ left, top: 20 }); }
      window.__video = { t, frame: f.n, frames: v.frames.length };
    };
    scrub.oninput = () => { stop(); show(Number(scrub.value)); };
    const stop = () => { cancelAnimationFrame(playing); playing = 0; $('#play').textContent = '▶ Play'; };
    $('#play').onclick = () => {
      if (playing) return stop();
      $('#play').textContent = '❚❚ Pause';
      let t = Number(scrub.value) >= end ? 0 : Number(scrub.value), last = performance.now();
      const step = (now) => {
        t += (now - last) / 1000; last = now;
        if (t >= end) { show(end); return stop(); }
        show(t); playing = requestAnimationFrame(step);
      };
      playing = requestAnimationFrame(step);
    };
    show(0);
  };

  // Follow a run until it ends (long-poll), then plot.
  // A queued run long-polls for its start; a running one is read every second, so that its
  // progress and time left move.
  const follow = async () => {
    while (alive && !DONE.includes(e.status)) {
      try {
        if (e.status === 'running') { await new Promise((r) => setTimeout(r, 1000)); e = await get(`/api/v1/experiments/${id}`); }
        else e = await get(`/api/v1/experiments/${id}?wait=10`);
      } catch (err) { ctx.banner(err.message, true); return; }
      if (alive) show();
    }
    if (alive) await plot();
  };
  follow();

  $('#again').onclick = () => navigate('/experiments/new', false, { request: e.request });
  $('#twin').onclick = async () => {
    try { const a = await post(`/api/v1/experiments/${id}/twin`); navigate(`/experiments/${a.id}`); }
    catch (err) { $('#err').textContent = err.message; }
  };
  $('#cancel').onclick = () => post(`/api/v1/experiments/${id}/cancel`).catch((err) => { $('#err').textContent = err.message; });
  $('#share').onsubmit = async (ev) => {
    ev.preventDefault();
    try { await post(`/api/v1/experiments/${id}/shares`, { user: ev.target.user.value.trim() }); e = await get(`/api/v1/experiments/${id}`); show(); ev.target.reset(); $('#err').textContent = ''; }
    catch (err) { $('#err').textContent = err.message; }
  };
  return () => { alive = false; cancelAnimationFrame(playing); charts.forEach(dispose); };
}
