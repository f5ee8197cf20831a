// A new experiment: the form, the trajectory's preview (reference and derivatives, computed
// by the gateway's own code), the stability verdict and the predicted attenuation of each
// mode as you type, and every refusal shown next to its field (from the problem+json).
import { get, post, esc, fmt } from '../api.js';
import { navigate } from '../app.js';
import { chart, dispose } from '../plot.js';

const num = (label, field, value, step, help = '') =>
  `<label>${label}<input type="number" name="${field}" data-field="${field}" value="${value}" step="${step}" inputmode="decimal"${help ? ` aria-describedby="h-${field}"` : ''}>
   <span class="err" data-err="${field}"></span>${help ? `<span class="muted help" id="h-${field}">${help}</span>` : ''}</label>`;

export function requestFrom(f) {
  const n = (k) => Number(f.elements[k].value);
  const kind = f.elements['trajectory.kind'].value;
  const trajectory = { kind };
  if (kind === 'bezier') Object.assign(trajectory, { order: n('trajectory.order'), target_rad: n('trajectory.target_rad'), duration_s: n('trajectory.duration_s') });
  if (kind === 'min-jerk') Object.assign(trajectory, { target_rad: n('trajectory.target_rad'), duration_s: n('trajectory.duration_s') });
  if (kind === 'step') Object.assign(trajectory, { target_rad: n('trajectory.target_rad') });
  return {
    rig: f.elements.rig.value,
    controller: f.elements.controller.value,
    gains: { alpha: n('gains.alpha'), alpha_hat: n('gains.alpha_hat'), beta: n('gains.beta'), kc: n('gains.kc'), df: n('gains.df') },
    trajectory,
    payload: { mass_kg: n('payload.mass_kg'), inertia_kgm2: 0 },
    duration_s: n('duration_s'),
    plant: f.elements.plant.value,
    seed: n('seed'),
    pacing: f.elements.pacing.value,
  };
}

export async function render(root, _, ctx) {
  const rigs = await get('/api/v1/rigs');
  const again = history.state && history.state.request;
  root.innerHTML = `
    <h1>New experiment</h1>
    <form id="f" novalidate>
      <fieldset><legend>Where and how</legend><div class="fields">
        <label>Rig<select name="rig" data-field="rig">${rigs.map((r) => `<option>${esc(r.id)}</option>`).join('')}</select><span class="err" data-err="rig"></span></label>
        <label>Pacing<select name="pacing" data-field="pacing"><option value="batch">batch (simulated, fast)</option><option value="realtime">realtime (the rig's 500 Hz loop)</option></select><span class="err" data-err="pacing"></span></label>
        <label>Controller<select name="controller" data-field="controller"><option value="irc">IRC + PD (the paper)</option><option value="pd">PD only</option><option value="irc-classic">classic IRC</option></select><span class="err" data-err="controller"></span></label>
        <label>Plant<select name="plant" data-field="plant"><option value="table1">Table I physics</option><option value="eq24">Eq. (24) model</option></select><span class="err" data-err="plant"></span></label>
        ${num('Payload (kg)', 'payload.mass_kg', 0.3, 0.01, '0 to 0.3 kg')}
        ${num('Duration (s)', 'duration_s', 5, 0.5)}
        ${num('Seed', 'seed', 1, 1)}
      </div></fieldset>
      <fieldset><legend>Gains</legend><div class="fields">
        ${num('α (s)', 'gains.alpha', 0.01, 0.001, 'inner-loop time constant')}
        ${num('α̂ (s)', 'gains.alpha_hat', 0.01, 0.001)}
        ${num('β (s)', 'gains.beta', 0.001, 0.0001)}
        ${num('Kc', 'gains.kc', 0.7, 0.05)}
        ${num('Df (N m/rad)', 'gains.df', 1, 0.05)}
      </div></fieldset>
      <fieldset><legend>Trajectory</legend><div class="fields">
        <label>Kind<select name="trajectory.kind" data-field="trajectory.kind"><option value="bezier">Bezier</option><option value="min-jerk">minimum jerk</option><option value="step">step</option></select><span class="err" data-err="trajectory.kind"></span></label>
        ${num('Order', 'trajectory.order', 4, 1)}
        ${num('Target (rad)', 'trajectory.target_rad', 0.5, 0.05)}
        ${num('Move time (s)', 'trajectory.duration_s', 1, 0.1)}
      </div><div id="preview" class="plot"></div></fieldset>
      <section class="card" aria-live="polite"><h2>Before you run it</h2><div id="verdict" class="muted">…</div></section>
      <p class="err" id="err" role="alert"></p>
      <button class="primary" type="submit">Run</button>
    </form>`;
  const f = root.querySelector('#f');
  if (again) fill(f, again);
  const preview = chart(root.querySelector('#preview'), 'Reference and its derivatives', [
    { label: 'θ (rad)', color: '#4e79a7' }, { label: 'dθ/dt (rad/s)', color: '#f28e2b' }, { label: 'd²θ/dt² (rad/s²)', color: '#59a14f', dash: [4, 3], scale: 'rad/s²' }], { height: 180, ylabel: 'rad, rad/s' });
  let seq = 0, t;
  const update = () => {
    clearTimeout(t);
    t = setTimeout(async () => {
      const my = ++seq;
      const r = requestFrom(f);
      clearErrors(root);
      const body = { controller: r.controller, gains: r.gains, payload: r.payload, plant: r.plant };
      try {
        const [st, frf, tr] = await Promise.all([
          post('/api/v1/analysis/stability', body),
          post('/api/v1/analysis/frf', { ...body, points: 200 }),
          post('/api/v1/analysis/trajectory', { trajectory: r.trajectory, duration_s: r.duration_s, points: 300 }),
        ]);
        if (my !== seq) return;
        preview.setData([tr.t, tr.theta, tr.dtheta, tr.ddtheta]);
        const iv = st.eq23.alpha_interval;
        root.querySelector('#verdict').innerHTML = `
          ${realtimeNote(r)}
          <p>Eq. (23): <strong class="${st.eq23.holds ? 'ok' : 'bad'}">${st.eq23.holds ? 'holds' : 'violated'}</strong>${iv ? `; α may lie in (${fmt(iv[0], 4)}, ${iv[1] === null ? '∞' : fmt(iv[1], 4)}) s with these gains` : '; no α satisfies it with these gains'}</p>
          <p>Closed loop over 0–0.3 kg: <strong class="${st.closed_loop.stable ? 'ok' : 'bad'}">${st.closed_loop.stable ? 'stable' : 'unstable'}</strong>
            (largest |z| ${fmt(st.closed_loop.max_z_abs, 4)})</p>
          <p>Predicted attenuation of the link's modes: ${frf.attenuation_db.map((a, i) => `mode ${i + 1}: <strong>${fmt(a, 1)} dB</strong>`).join(', ')}</p>
          <details><summary>Closed-loop poles (z)</summary><p class="small">${st.closed_loop.poles.map((p) => `${fmt(p.re, 4)}${p.im >= 0 ? '+' : '−'}${fmt(Math.abs(p.im), 4)}i`).join(', ')}</p></details>`;
      } catch (e) {
        if (my !== seq) return;
        showError(root, e);
        root.querySelector('#verdict').textContent = 'Fix the highlighted field to see the verdict.';
      }
    }, 250);
  };
  // A realtime run uses the payload mounted on the rig: offer it.
  const mounted = () => {
    if (f.elements.pacing.value !== 'realtime') { document.getElementById('h-payload.mass_kg').textContent = '0 to 0.3 kg'; return; }
    const r = rigs.find((x) => x.id === f.elements.rig.value);
    if (r) { f.elements['payload.mass_kg'].value = r.mounted_payload.mass_kg; root.querySelector('[data-err="payload.mass_kg"]').textContent = ''; }
    document.getElementById('h-payload.mass_kg').textContent = r ? `realtime: the payload mounted on ${r.id} (${r.mounted_payload.mass_kg} kg)` : '';
  };
  f.elements.pacing.addEventListener('change', mounted);
  f.elements.rig.addEventListener('change', mounted);
  // A realtime run on the rig as it is now: a latched fault refuses it, and a slot that ends
  // before the run would stop it (and its metrics with it).
  const realtimeNote = (r) => {
    if (r.pacing !== 'realtime') return '';
    const rig = rigs.find((x) => x.id === r.rig);
    if (!rig) return '';
    if (rig.fault) return `<p class="bad">${esc(rig.id)} is stopped (${esc(rig.fault.cause)}): a realtime run is refused until an instructor clears the fault.</p>`;
    const l = rig.lease;
    if (l && l.state === 'booked' && l.ends_at) {
      const left = (Date.parse(l.ends_at) - Date.now()) / 1000;
      if (r.duration_s > left) return `<p class="bad">This run needs ${Math.round(r.duration_s)} s but the slot on ${esc(rig.id)} ends in ${Math.max(0, Math.round(left))} s: it would be stopped at the slot's end, without metrics. Shorten it, or extend the slot.</p>`;
    }
    return '';
  };
  // Only the fields the chosen path uses.
  const kindFields = () => {
    const k = f.elements['trajectory.kind'].value;
    const show = { order: k === 'bezier', duration_s: k !== 'step' };
    for (const [name, on] of Object.entries(show)) f.elements[`trajectory.${name}`].closest('label').hidden = !on;
  };
  f.elements['trajectory.kind'].addEventListener('change', kindFields);
  kindFields();
  f.addEventListener('input', update);
  update();
  f.onsubmit = async (e) => {
    e.preventDefault();
    clearErrors(root);
    try {
      const r = await post('/api/v1/experiments', requestFrom(f));
      navigate(`/experiments/${r.id}`);
    } catch (err) { showError(root, err); }
  };
  return () => { clearTimeout(t); dispose(preview); };
}

function fill(f, r) {
  const set = (k, v) => { if (f.elements[k] && v !== undefined && v !== null) f.elements[k].value = v; };
  set('rig', r.rig); set('pacing', r.pacing); set('controller', r.controller); set('plant', r.plant);
  set('payload.mass_kg', r.payload?.mass_kg); set('duration_s', r.duration_s); set('seed', r.seed);
  for (const g of ['alpha', 'alpha_hat', 'beta', 'kc', 'df']) set(`gains.${g}`, r.gains?.[g]);
  set('trajectory.kind', r.trajectory?.kind);
  for (const k of ['order', 'target_rad', 'duration_s']) set(`trajectory.${k}`, r.trajectory?.[k]);
}

export function clearErrors(root) {
  for (const e of root.querySelectorAll('[data-err]')) e.textContent = '';
  for (const i of root.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
  const g = root.querySelector('#err'); if (g) g.textContent = '';
}

export function showError(root, e) {
  const slot = e.field && root.querySelector(`[data-err="${CSS.escape(e.field)}"]`);
  if (slot) {
    slot.textContent = e.message;
    const input = root.querySelector(`[data-field="${CSS.escape(e.field)}"]`);
    if (input) input.setAttribute('aria-invalid', 'true');
  } else {
    const g = root.querySelector('#err'); if (g) g.textContent = e.message;
  }
}
