// Frequency response: the Bode magnitude of the model's open loop G_m G_2 (theta_m_ref to
// Gamma_c, the model of Fig. 5) and of the closed loop theta_t_ref to Gamma_c with the chosen
// gains (Fig. 6), beside the model's modes for the payload. Recomputed as you type. "Tune"
// asks the gateway for Kc, Df: it ranks the map by damping and decay rate, simulates the best,
// and proposes the one that settles soonest with the least residual vibration; the page says
// so, compares the proposal's damping and decay with the base gains' (why less damping can
// settle sooner), and draws the map it searched as a heat map with its legend.
import { get, post, esc, fmt, say } from '../api.js';
import { chart, dispose } from '../plot.js';
import { navigate } from '../app.js';
import { identifyCard } from './identify.js';

export async function render(root) {
  root.innerHTML = `
    <h1>Frequency response</h1>
    <form id="f" class="card"><div class="fields">
      <label>Controller<select name="controller"><option value="irc">IRC + PD</option><option value="pd">PD only</option><option value="irc-classic">classic IRC</option></select></label>
      <label>Plant<select name="plant"><option value="table1">Table I physics</option><option value="eq24">Eq. (24) model</option></select></label>
      <label>Payload (kg)<input type="number" name="mass_kg" value="0" step="0.05" min="0" max="0.3"></label>
      <label>α (s)<input type="number" name="alpha" value="0.01" step="0.001"></label>
      <label>α̂ (s)<input type="number" name="alpha_hat" value="0.01" step="0.001"></label>
      <label>β (s)<input type="number" name="beta" value="0.001" step="0.0001"></label>
      <label>Kc<input type="number" name="kc" value="0.7" step="0.05"></label>
      <label>Df (N m/rad)<input type="number" name="df" value="1" step="0.05"></label>
    </div><p class="err" id="err" role="alert"></p></form>
    <div class="plot" id="bode"></div>
    <div class="grid"><section class="card"><h2>The model's modes</h2><table id="modes"></table></section>
      <section class="card"><h2>Attenuation at the modes</h2><p id="att" class="muted"></p></section></div>
    <section class="card" id="tune-card"><h2>Tune Kc, Df over 0–0.3 kg</h2>
      <p class="row"><button id="tune" class="primary">Tune</button> <button id="use" hidden>Use these gains</button> <button id="run-them" hidden>New experiment with them</button>
      </p>
      <p class="small">What it optimises: the gains are scored by the damping ratio ζ of the first two modes over
        0–0.3 kg (Eq. (23) must hold); the best by damping and the best by decay rate are simulated on the arm at the
        lightest and heaviest payload, and the one with the <strong>shortest worst-case settling time and least
        residual vibration</strong> is proposed. <a href="/help#frf">Why its ζ can be lower than yours</a>.</p>
      <div id="tune-out" class="small" role="status" aria-live="polite"></div>
      <canvas id="map" class="map" width="480" height="360" role="img" aria-label="Heat map of the damping ratio over Kc and Df, with the proposal and your gains ringed" hidden></canvas>
      <p id="map-legend" class="small legend" hidden></p></section>`;
  const f = root.querySelector('#f');
  const bode = chart(root.querySelector('#bode'), 'Magnitude (dB): open loop Gm·G2 (θm ref → Γc) and closed loop (θt ref → Γc), Fig. 6', [
    { label: 'open loop Gm·G2 (input θm ref, output Γc)', color: '#888888', dash: [5, 3] },
    { label: 'closed loop (input θt ref, output Γc)', color: '#e15759' }], { height: 300, xlog: true, xlabel: 'f (Hz)', ylabel: '|Γc / input| (dB)' });
  let t, seq = 0;
  const update = () => {
    clearTimeout(t);
    t = setTimeout(async () => {
      const my = ++seq;
      const n = (k) => Number(f.elements[k].value);
      const body = { controller: f.controller.value, plant: f.plant.value, payload: { mass_kg: n('mass_kg'), inertia_kgm2: 0 },
        gains: { alpha: n('alpha'), alpha_hat: n('alpha_hat'), beta: n('beta'), kc: n('kc'), df: n('df') }, points: 400 };
      try {
        const [r, m] = await Promise.all([post('/api/v1/analysis/frf', body), get(`/api/v1/model?plant=${body.plant}&payload_kg=${body.payload.mass_kg}`)]);
        if (my !== seq) return;
        root.querySelector('#err').textContent = '';
        bode.setData([r.frequency_hz, r.open_loop_db, r.closed_loop_db]);
        root.querySelector('#modes').innerHTML = '<tr><th scope="col">Mode</th><th scope="col">f (Hz)</th><th scope="col">ζ</th></tr>' +
          m.modes.map((x, i) => `<tr><td>${i + 1}</td><td>${fmt(x.frequency_hz, 2)}</td><td>${fmt(x.damping_ratio, 4)}</td></tr>`).join('');
        root.querySelector('#att').innerHTML = r.attenuation_db.map((a, i) => `mode ${i + 1}: <strong>${fmt(a, 1)} dB</strong>`).join(', ') + `; tip DC gain ${fmt(r.tip_dc_gain, 3)}`;
      } catch (e) { if (my === seq) root.querySelector('#err').textContent = say(e); }
    }, 200);
  };
  f.addEventListener('input', update);
  update();

  // The tune's map: damping ratio over the log grid, infeasible points blank, the proposal
  // ringed. Colours from low (light) to high (dark) damping.
  const draw = (t) => {
    const c = root.querySelector('#map'), g = c.getContext('2d');
    c.hidden = false;
    const { kc, df, damping } = t.map;
    const fg = getComputedStyle(document.documentElement).getPropertyValue('--fg').trim() || '#1b1d21';
    const vals = damping.flat().filter((v) => v != null);
    const lo = Math.min(...vals), hi = Math.max(...vals);
    const L = 56, B = 40, W = c.width - L - 10, H = c.height - B - 10;
    g.clearRect(0, 0, c.width, c.height);
    const cw = W / kc.length, ch = H / df.length;
    damping.forEach((row, i) => row.forEach((v, j) => {
      if (v == null) return;
      const x = (v - lo) / Math.max(hi - lo, 1e-12);
      g.fillStyle = `hsl(210, 70%, ${85 - 60 * x}%)`;
      g.fillRect(L + i * cw, 10 + H - (j + 1) * ch, Math.ceil(cw), Math.ceil(ch));
    }));
    const lx = (k) => L + W * Math.log(k / kc[0]) / Math.log(kc[kc.length - 1] / kc[0]);
    const ly = (d) => 10 + H - H * Math.log(d / df[0]) / Math.log(df[df.length - 1] / df[0]);
    g.strokeStyle = '#e15759'; g.lineWidth = 2;
    for (const [gs, r] of [[t.best.gains, 7], [t.base.gains, 4]]) { g.beginPath(); g.arc(lx(gs.kc), ly(gs.df), r, 0, 2 * Math.PI); g.stroke(); }
    g.fillStyle = fg; g.font = '12px sans-serif';
    g.fillText('Kc (log)', L + W / 2 - 20, c.height - 8);
    g.fillText(kc[0].toPrecision(2), L, 10 + H + 14); g.fillText(kc[kc.length - 1].toPrecision(2), L + W - 20, 10 + H + 14);
    g.save(); g.translate(14, 10 + H / 2 + 40); g.rotate(-Math.PI / 2); g.fillText('Df (N m/rad, log)', 0, 0); g.restore();
    g.fillText(df[0].toPrecision(2), 22, 10 + H); g.fillText(df[df.length - 1].toPrecision(2), 22, 20);
    const leg = root.querySelector('#map-legend');
    leg.hidden = false;
    leg.innerHTML = `Colour: ζ, the smallest damping ratio over the payloads, <span class="ramp" aria-hidden="true"></span>
      from ${lo.toFixed(3)} (light) to ${hi.toFixed(3)} (dark); blank: Eq. (23) fails or a pole is too slow.
      <span class="ring big" aria-hidden="true"></span> the proposal, <span class="ring" aria-hidden="true"></span> your gains.`;
  };
  let tuned = null;
  let tunedOn = f.plant.value;
  const runTune = async (plant = f.plant.value) => {
    tunedOn = plant;
    const out = root.querySelector('#tune-out');
    out.textContent = typeof plant === 'string' ? 'Searching…' : `Searching on identified model ${plant.identified}…`;
    root.querySelector('#tune-card').scrollIntoView({ block: 'nearest' });
    const n = (k) => Number(f.elements[k].value);
    try {
      const t = await post('/api/v1/analysis/tune', { plant, gains: { alpha: n('alpha'), alpha_hat: n('alpha_hat'), beta: n('beta'), kc: n('kc'), df: n('df') } });
      tuned = t;
      const b = t.best.gains, mine = t.verification[0], base = t.base_verification;
      const at = (r, k) => r.runs[r.runs.length - 1][k];
      const heavy = fmt(t.verify_payloads_kg[t.verify_payloads_kg.length - 1], 2);
      const lessDamped = t.best.min_damping < t.base.min_damping;
      out.innerHTML = `<p>Proposal <strong>Kc ${fmt(b.kc, 3)}, Df ${fmt(b.df, 3)}</strong> (Eq. (23) ${t.best.eq23_holds ? 'holds' : 'violated'}; searched in ${fmt(t.elapsed_s, 2)} s).</p>
        ${typeof plant === 'string' ? '' : `<p>Designed on <strong>identified model ${plant.identified}</strong>, not on the ${esc(f.plant.value)} model.</p>`}
        <table class="compact"><thead><tr><th scope="col"><span class="sr-only">Figure</span></th><th scope="col">Proposal</th><th scope="col">Yours</th></tr></thead><tbody>
        <tr><th scope="row">Settling time at ${heavy} kg</th><td>${fmt(at(mine, 'settling_time_s'), 2)} s</td><td>${fmt(at(base, 'settling_time_s'), 2)} s</td></tr>
        <tr><th scope="row">Residual vibration at ${heavy} kg</th><td>${fmt(at(mine, 'residual_vibration_rms_rad'), 4)} rad</td><td>${fmt(at(base, 'residual_vibration_rms_rad'), 4)} rad</td></tr>
        <tr><th scope="row">Smallest damping ratio ζ</th><td>${fmt(t.best.min_damping, 3)}</td><td>${fmt(t.base.min_damping, 3)}</td></tr>
        <tr><th scope="row">Slowest decay rate</th><td>${fmt(t.best.decay_per_s, 2)} 1/s</td><td>${fmt(t.base.decay_per_s, 2)} 1/s</td></tr></tbody></table>
        ${!lessDamped ? '' : t.best.decay_per_s >= t.base.decay_per_s
    ? '<p>Its damping ratio is lower than yours, yet it settles sooner: settling depends on how fast the slowest vibration dies out (its decay rate, ζ times the frequency), and the proposal’s is higher.</p>'
    : '<p>Its damping ratio is lower than yours: it was chosen for settling time and residual vibration in the simulated runs, not for ζ.</p>'}`;
      root.querySelector('#use').hidden = false;
      root.querySelector('#run-them').hidden = false;
      draw(t);
    } catch (e) { out.textContent = say(e); }
  };
  // The proposal into the New experiment form (the rest of the form as it defaults).
  root.querySelector('#run-them').onclick = () => {
    if (!tuned) return;
    const n = (k) => Number(f.elements[k].value);
    navigate('/experiments/new', false, { request: { controller: f.controller.value, plant: typeof tunedOn === 'string' ? tunedOn : f.plant.value, payload: { mass_kg: n('mass_kg') },
      gains: { alpha: n('alpha'), alpha_hat: n('alpha_hat'), beta: n('beta'), kc: tuned.best.gains.kc, df: tuned.best.gains.df } } });
  };
  root.querySelector('#tune').onclick = () => runTune();
  identifyCard(root, f, (plant) => runTune(plant));
  root.querySelector('#use').onclick = () => {
    if (!tuned) return;
    f.elements.kc.value = tuned.best.gains.kc.toFixed(4);
    f.elements.df.value = tuned.best.gains.df.toFixed(4);
    update();
  };
  return () => { clearTimeout(t); dispose(bode); };
}
