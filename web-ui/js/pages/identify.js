// "Identify this arm" on the frequency-response page (issue 26): the gateway designs the
// identification experiment for the payload and gains of the form (a periodic multisine
// under the IRC loop), runs it, and identifies the arm from its record: each mode with its
// 95 % intervals beside the model's, and the verdict (reliable, or each reason with what to
// do). A reliable model can be tuned on.
import { get, post, esc, fmt, say } from '../api.js';

export function identifyCard(root, f, onTuned) {
  const card = document.createElement('section');
  card.className = 'card';
  card.id = 'identify-card';
  card.innerHTML = `<h2>Identify this arm</h2>
    <p class="small">The gateway designs an experiment for the payload and gains above: a periodic multisine on the tip
      reference, dense around the modes the model predicts, as loud as the limits allow, under the IRC loop (which
      damps the link, so the record settles quickly). The record is averaged period by period; the spread between
      periods gives each mode's interval. Longer records give narrower intervals.</p>
    <form id="id-form" class="row">
      <label class="inline">Rig <select name="rig"></select></label>
      <label class="inline">Length <select name="quality"><option value="quick">quick</option><option value="standard" selected>standard</option><option value="thorough">thorough</option></select></label>
      <label class="inline">Pacing <select name="pacing"><option value="batch">batch (simulated, fast)</option><option value="realtime">realtime (the rig)</option></select></label>
      <button class="primary">Design and run</button>
    </form>
    <p id="id-promise" class="small muted"></p>
    <div id="id-run" class="row" hidden><progress id="id-progress" max="1" value="0" aria-label="Progress of the identification experiment"></progress><span id="id-left" class="muted small"></span></div>
    <p id="id-out" class="small" role="status" aria-live="polite"></p>
    <div class="scroll" tabindex="0"><table id="id-modes" class="compact" hidden></table></div>
    <div id="id-verdict"></div>`;
  root.append(card);
  const $ = (s) => card.querySelector(s);
  const form = $('#id-form');
  get('/api/v1/rigs').then((rigs) => { form.rig.innerHTML = rigs.map((r) => `<option>${esc(r.id)}</option>`).join(''); }).catch(() => {});
  const body = () => {
    const n = (k) => Number(f.elements[k].value);
    return { rig: form.rig.value || 'sim', payload: { mass_kg: n('mass_kg'), inertia_kgm2: 0 }, plant: f.plant.value,
      gains: { alpha: n('alpha'), alpha_hat: n('alpha_hat'), beta: n('beta'), kc: n('kc'), df: n('df') },
      quality: form.quality.value, pacing: form.pacing.value };
  };
  // What each length gives, stated before it runs.
  const promise = async () => {
    try {
      const d = await post('/api/v1/analysis/identification-design', body());
      $('#id-promise').textContent = `${d.quality}: ${d.promise}. ${d.periods} periods of ${d.period_s} s after a ${d.settle_s} s fade-in, ${d.lines} lines ${fmt(d.resolution_hz, 3)} Hz apart, ${fmt(d.rms_rad * 1000, 2)} mrad RMS; the model predicts modes at ${d.predicted_modes_hz.map((x) => fmt(x, 2)).join(', ')} Hz.`;
      return d;
    } catch (e) { $('#id-promise').textContent = say(e); return null; }
  };
  form.quality.onchange = promise;
  form.pacing.onchange = promise;
  // The plan follows the form above (payload, gains, plant).
  let pt;
  f.addEventListener('input', () => { clearTimeout(pt); pt = setTimeout(promise, 400); });
  form.onsubmit = async (ev) => {
    ev.preventDefault();
    const out = $('#id-out');
    $('#id-modes').hidden = true; $('#id-verdict').innerHTML = '';
    const key = card.querySelector('#id-key'); if (key) key.remove();
    const d = await promise();
    if (!d) return;
    let e;
    try { e = await post('/api/v1/experiments', d.request); } catch (x) { out.textContent = say(x); return; }
    out.innerHTML = `Recording <a href="/experiments/${e.id}">experiment #${e.id}</a>…`;
    $('#id-run').hidden = false;
    while (!['succeeded', 'failed', 'cancelled', 'aborted'].includes(e.status)) {
      await new Promise((r) => setTimeout(r, 1000));
      try { e = await get(`/api/v1/experiments/${e.id}`); } catch (x) { out.textContent = say(x); return; }
      const p = Math.max(0, Math.min(1, e.progress || 0));
      $('#id-progress').value = p;
      $('#id-left').textContent = `${Math.round(p * 100)} %${d.request.pacing === 'realtime' ? `, about ${Math.round(d.duration_s * (1 - p))} s left` : ''}`;
    }
    $('#id-run').hidden = true;
    if (e.status !== 'succeeded') { out.innerHTML = `Experiment <a href="/experiments/${e.id}">#${e.id}</a> ${esc(e.status)}${e.error ? ': ' + esc(e.error) : ''}.`; return; }
    out.textContent = 'Identifying…';
    let m;
    try { m = await post('/api/v1/analysis/identify', { experiment: e.id }); } catch (x) { out.textContent = say(x); return; }
    const truth = await get(`/api/v1/model?plant=${encodeURIComponent(typeof d.request.plant === 'string' ? d.request.plant : 'table1')}&payload_kg=${d.request.payload.mass_kg}`).catch(() => null);
    out.innerHTML = `Model ${m.id} from <a href="/experiments/${e.id}">experiment #${e.id}</a>: ${m.modes.length} mode${m.modes.length === 1 ? '' : 's'} (the order chosen by the data), misfit ${fmt(m.misfit, 2)} (1 is the noise).`;
    const ci = (a, d) => (a ? `[${fmt(a[0], d)}, ${fmt(a[1], d)}]` : '–');
    $('#id-modes').innerHTML = `<caption class="small muted">Identified modes, 95 % intervals${truth ? '; the model’s prediction beside' : ''}</caption>
      <thead><tr><th scope="col">Mode</th><th scope="col">f (Hz)</th><th scope="col">95 % interval (Hz)</th><th scope="col">ζ</th><th scope="col">95 % interval</th>${truth ? '<th scope="col">Model f, ζ</th>' : ''}<th scope="col">SNR (dB)</th></tr></thead>
      <tbody>${m.modes.map((x, i) => `<tr><td>${i + 1}</td><td>${fmt(x.frequency_hz, 4)}</td><td>${ci(x.frequency_ci_hz, 4)}</td><td>${fmt(x.damping_ratio, 5)}</td><td>${ci(x.damping_ci, 5)}</td>${truth ? `<td>${truth.modes[i] ? `${fmt(truth.modes[i].frequency_hz, 4)}, ${fmt(truth.modes[i].damping_ratio, 5)}` : '–'}</td>` : ''}<td>${fmt(x.snr_db, 0)}</td></tr>`).join('')}</tbody>`;
    $('#id-modes').hidden = false;
    $('#id-modes').insertAdjacentHTML('afterend', `<p class="small muted" id="id-key">f: each mode's frequency; ζ: its damping ratio (how fast
      its vibration dies out: the smaller, the longer it rings); the interval is where the true value lies with 95 % confidence,
      from how much the periods differ; SNR: how far the measured lines stand above the noise; misfit: how well the model explains
      the data, 1 meaning to within the noise.</p>`);
    $('#id-verdict').innerHTML = m.reliable
      ? `<p><strong class="ok">Reliable</strong>: every mode within 1 % (frequency) and 25 % (damping) at 95 %. <button id="id-tune" class="primary">Tune on this model</button></p>`
      : `<p><strong class="bad">Not reliable</strong>; a tune refuses it unless asked:</p><ul>${m.reasons.map((r) => `<li>${esc(r.message)}. <em>${esc(r.advice)}</em></li>`).join('')}</ul>`;
    const t = $('#id-tune');
    if (t) t.onclick = () => onTuned({ identified: m.id });
    card.dataset.model = String(m.id);
    card.dataset.reliable = String(m.reliable);
  };
  promise();
}
