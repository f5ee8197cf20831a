// Results: the caller's experiments (staff: everyone's) with status and key metrics, newest
// first, a page at a time; pick runs to compare them.
import { get, esc, fmt, ago } from '../api.js';
import { navigate } from '../app.js';

const STATUSES = ['', 'queued', 'running', 'succeeded', 'failed', 'aborted', 'cancelled'];

export async function render(root, _, ctx) {
  const q = new URLSearchParams(location.search);
  root.innerHTML = `
    <h1>Results</h1>
    <form id="filter" class="row">
      <label class="inline">Status <select name="status">${STATUSES.map((s) => `<option value="${s}"${q.get('status') === s ? ' selected' : ''}>${s || 'any'}</option>`).join('')}</select></label>
      <label class="inline">Rig <input name="rig" value="${esc(q.get('rig') || '')}" size="8"></label>
      <button type="submit">Filter</button>
      <a class="button primary" href="/experiments/new">New experiment</a>
      <button type="button" id="cmp" disabled>Compare selected</button>
    </form>
    <div class="scroll" tabindex="0"><table id="t"><caption class="sr-only">Experiments</caption><thead><tr>
      <th scope="col"><span class="sr-only">Select</span></th><th scope="col">#</th><th scope="col">Status</th><th scope="col">Controller</th>
      <th scope="col">Payload</th><th scope="col">Pacing</th><th scope="col" class="wide">Owner</th><th scope="col">Settling (s)</th>
      <th scope="col">Overshoot (%)</th><th scope="col" class="wide">Residual vib. (rad)</th><th scope="col" class="wide">Created</th></tr></thead><tbody></tbody></table></div>
    <p><button id="more" hidden>More</button> <span id="count" class="muted"></span></p>`;
  const tbody = root.querySelector('tbody');
  const picked = new Set();
  let cursor = null, shown = 0;
  const load = async () => {
    const p = new URLSearchParams({ limit: '50' });
    // Only a status the list knows (a hand-edited address must not end in an API error).
    if (STATUSES.includes(q.get('status')) && q.get('status')) p.set('status', q.get('status'));
    if (q.get('rig')) p.set('rig', q.get('rig'));
    if (cursor) p.set('cursor', cursor);
    const page = await get('/api/v1/experiments?' + p);
    for (const e of page.items) {
      const m = e.metrics || {};
      const tr = document.createElement('tr');
      tr.innerHTML = `<td><input type="checkbox" aria-label="Select experiment ${e.id}" value="${e.id}"></td>
        <td><a href="/experiments/${e.id}">${e.id}</a></td><td><span class="badge st-${esc(e.status)}">${esc(e.status)}</span>${e.status === 'running' ? ' ' + Math.round(e.progress * 100) + ' %' : ''}</td>
        <td>${esc(e.request.controller)}</td><td>${fmt(e.request.payload.mass_kg, 2)} kg</td><td>${esc(e.request.pacing)}</td><td class="wide">${esc(e.owner)}</td>
        <td>${fmt(m.settling_time_s, 3)}</td><td>${fmt(m.overshoot_pct, 1)}</td><td class="wide">${fmt(m.residual_vibration_rms_rad, 5)}</td><td class="wide">${esc(ago(e.created_at))}</td>`;
      tbody.append(tr);
    }
    shown += page.items.length;
    cursor = page.next_cursor || null;
    root.querySelector('#more').hidden = !cursor;
    root.querySelector('#count').textContent = shown === 0 ? 'No experiments yet.' : `${shown} shown`;
  };
  await load();
  root.querySelector('#more').onclick = load;
  tbody.addEventListener('change', (e) => {
    if (e.target.type !== 'checkbox') return;
    if (e.target.checked) picked.add(e.target.value); else picked.delete(e.target.value);
    root.querySelector('#cmp').disabled = picked.size < 2;
  });
  root.querySelector('#cmp').onclick = () => navigate('/compare?ids=' + [...picked].join(','));
  root.querySelector('#filter').onsubmit = (e) => {
    e.preventDefault();
    const f = e.target, p = new URLSearchParams();
    if (f.status.value) p.set('status', f.status.value);
    if (f.rig.value.trim()) p.set('rig', f.rig.value.trim());
    navigate('/experiments' + (p.toString() ? '?' + p : ''));
  };
}
