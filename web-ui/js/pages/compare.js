// Compare: runs overlaid on one time axis (pd vs irc, 0 vs 0.3 kg: the paper's Figs. 7-9
// in one view): joint angle (Fig. 7), coupling torque (Fig. 8), estimated tip angle (Fig. 9),
// the simulated true tip angle and the voltage, and the metrics side by side.
// The address keeps the selection: /compare?ids=1,2.
import { get, esc, fmt } from '../api.js';
import { navigate } from '../app.js';
import { chart, dispose } from '../plot.js';

const PALETTE = ['#4e79a7', '#e15759', '#59a14f', '#f28e2b', '#b07aa1', '#76b7b2'];
// [signal, title, the reference drawn dotted with it]
const PLOTS = [['theta_m', 'Joint angle θm (rad), Fig. 7', 'theta_m_ref'], ['gamma_c', 'Coupling torque Γc (N m), Fig. 8', null],
  ['theta_t_est', 'Estimated tip angle θt est (rad), Fig. 9', 'theta_t_ref'], ['theta_t', 'Tip angle θt (rad), the simulation\'s ground truth', 'theta_t_ref'],
  ['voltage', 'Motor voltage V (V)', null]];

const label = (e) => `#${e.id} ${e.request.controller}, ${e.request.payload.mass_kg} kg`;

export async function render(root) {
  const ids = (new URLSearchParams(location.search).get('ids') || '').split(',').map((s) => s.trim()).filter((s) => /^\d+$/.test(s)).slice(0, 6);
  const recent = await get('/api/v1/experiments?status=succeeded&limit=30');
  root.innerHTML = `
    <h1>Compare runs</h1>
    <form id="pick" class="card"><fieldset><legend>Runs to overlay (up to 6)</legend><div class="checks">
      ${recent.items.map((e) => `<label class="inline"><input type="checkbox" name="id" value="${e.id}"${ids.includes(String(e.id)) ? ' checked' : ''}> ${esc(label(e))}</label>`).join('') || '<span class="muted">No finished runs yet.</span>'}
    </div></fieldset><button class="primary">Compare</button></form>
    <div id="out"></div>`;
  root.querySelector('#pick').onsubmit = (ev) => {
    ev.preventDefault();
    const chosen = [...ev.target.querySelectorAll('input[name=id]:checked')].map((i) => i.value);
    navigate('/compare?ids=' + chosen.join(','));
  };
  const out = root.querySelector('#out');
  if (ids.length === 0) { out.innerHTML = '<p class="muted">Pick two or more runs.</p>'; return; }
  const runs = await Promise.all(ids.map((id) => get(`/api/v1/experiments/${id}`)));
  const data = await Promise.all(runs.map((e) => e.sample_count > 0 ? get(e.links.samples_json) : { samples: [] }));
  // One time axis: every record is at 500 Hz from t = 0, so rows line up by index.
  const n = Math.max(...data.map((d) => d.samples.length));
  const t = new Float64Array(n);
  for (let i = 0; i < n; i++) t[i] = i * 0.002;
  const column = (d, k) => { const a = new Array(n).fill(null); d.samples.forEach((s, i) => { a[i] = s[k]; }); return a; };
  out.innerHTML = `<div class="scroll" tabindex="0"><table id="cmp-metrics"><thead><tr><th scope="col">Metric</th>${runs.map((e, i) => `<th scope="col"><span class="swatch" data-color="${i}"></span><a href="/experiments/${e.id}">${esc(label(e))}</a></th>`).join('')}</tr></thead><tbody>
    ${[['settling_time_s', 'Settling time (s)', 3], ['overshoot_pct', 'Overshoot (%)', 2], ['residual_vibration_rms_rad', 'Residual vibration RMS (rad)', 6],
       ['peak_gamma_c_nm', 'Peak Γc (N m)', 4], ['peak_voltage_v', 'Peak V (V)', 3]].map(([k, l, d]) => `<tr><th scope="row">${l}</th>${runs.map((e) => `<td>${e.metrics ? fmt(e.metrics[k], d) : '–'}</td>`).join('')}</tr>`).join('')}
    </tbody></table></div><div class="plots">${PLOTS.map(([k]) => `<div class="plot" id="c-${k}"></div>`).join('')}</div>`;
  for (const sw of out.querySelectorAll('.swatch')) sw.style.background = PALETTE[Number(sw.dataset.color)];
  const charts = PLOTS.map(([k, title, ref]) => {
    const series = runs.map((e, i) => ({ label: label(e), color: PALETTE[i % PALETTE.length] }));
    if (ref) series.unshift({ label: `reference (#${runs[0].id})`, color: '#888888', dash: [2, 3] });
    const c = chart(out.querySelector(`#c-${k}`), title, series, { height: 200, sync: { key: 'cmp' } });
    c.setData([t, ...(ref ? [column(data[0], ref)] : []), ...data.map((d) => column(d, k))]);
    return c;
  });
  return () => charts.forEach(dispose);
}
