// Frequency response: the Bode magnitude of the model's open loop G_m G_2 (theta_m_ref to
// Gamma_c, the model of Fig. 5) and of the closed loop theta_t_ref to Gamma_c with the chosen
// gains (Fig. 6), beside the model's modes for the payload. Recomputed as you type.
import { get, post, esc, fmt } from '../api.js';
import { chart, dispose } from '../plot.js';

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
      <section class="card"><h2>Attenuation at the modes</h2><p id="att" class="muted"></p></section></div>`;
  const f = root.querySelector('#f');
  const bode = chart(root.querySelector('#bode'), 'Magnitude (dB): open loop Gm·G2 (θm ref → Γc) and closed loop (θt ref → Γc), Fig. 6', [
    { label: 'open loop Gm G2', color: '#888888', dash: [5, 3] }, { label: 'closed loop', color: '#e15759' }], { height: 300, xlog: true, xlabel: 'f (Hz)', ylabel: 'dB' });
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
      } catch (e) { if (my === seq) root.querySelector('#err').textContent = (e.field ? e.field + ': ' : '') + e.message; }
    }, 200);
  };
  f.addEventListener('input', update);
  update();
  return () => { clearTimeout(t); dispose(bode); };
}
