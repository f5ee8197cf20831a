// Class runs, for instructors: every experiment in a date range (the same list API a script
// reads), grouped by student, by day or by booked slot, with the metrics side by side,
// filters, and the table as CSV for grading (made in the browser from what is shown, so it
// is exactly the table on the screen).
import { get, esc, fmt, when, say } from '../api.js';

const STATUSES = ['', 'succeeded', 'failed', 'aborted', 'cancelled', 'running', 'queued'];
const GROUPS = { student: 'student', day: 'day', booking: 'booked slot' };
const MAX = 5000; // runs fetched at most (10 pages of 500)
// The table's metric columns: [key, heading, digits].
const METRICS = [['settling_time_s', 'Settling (s)', 3], ['overshoot_pct', 'Overshoot (%)', 2],
  ['residual_vibration_rms_rad', 'Residual vib. (rad)', 5], ['steady_state_error_t_rad', 'Steady tip error (rad)', 5],
  ['peak_voltage_v', 'Peak V (V)', 2]];

const day = (d) => `${d.getFullYear()}-${String(d.getMonth() + 1).padStart(2, '0')}-${String(d.getDate()).padStart(2, '0')}`;

export async function render(root, _, ctx) {
  if (!ctx.me || ctx.me.role === 'student') { root.innerHTML = '<h1>Class runs</h1><p>This page is for instructors and admins.</p>'; return; }
  const q = new URLSearchParams(location.search);
  const today = new Date();
  const weekAgo = new Date(today.getTime() - 6 * 86400000);
  const v = (k, d) => esc(q.get(k) ?? d);
  root.innerHTML = `
    <h1>Class runs</h1>
    <form id="filter" class="card"><div class="fields">
      <label>From (day)<input type="date" name="from" value="${v('from', day(weekAgo))}" required></label>
      <label>To (day, included)<input type="date" name="to" value="${v('to', day(today))}" required></label>
      <label>Student<input name="owner" list="people" value="${v('owner', '')}" placeholder="everyone" autocomplete="off"></label>
      <label>Rig<input name="rig" value="${v('rig', '')}" placeholder="every rig" autocomplete="off"></label>
      <label>Status<select name="status">${STATUSES.map((s) => `<option value="${s}"${(q.get('status') ?? 'succeeded') === s ? ' selected' : ''}>${s || 'any'}</option>`).join('')}</select></label>
      <label>Group by<select name="group">${Object.entries(GROUPS).map(([k, l]) => `<option value="${k}"${(q.get('group') ?? 'student') === k ? ' selected' : ''}>${l}</option>`).join('')}</select></label>
    </div><datalist id="people"></datalist>
    <p class="row"><button class="primary" type="submit">Show</button> <a class="button" id="csv" download>Download CSV</a>
      <span id="count" class="muted" role="status" aria-live="polite"></span></p><p class="err" id="err" role="alert"></p></form>
    <div class="scroll" tabindex="0"><table id="runs"><caption class="sr-only">Experiments of the class</caption></table></div>`;
  const f = root.querySelector('#filter');
  get('/api/v1/users').then((us) => {
    root.querySelector('#people').innerHTML = us.filter((u) => u.role === 'student').map((u) => `<option value="${esc(u.name)}">`).join('');
  }).catch(() => {});

  const load = async () => {
    const err = root.querySelector('#err');
    err.textContent = '';
    const from = new Date(f.from.value + 'T00:00:00'), to = new Date(f.to.value + 'T00:00:00');
    if (Number.isNaN(from.getTime()) || Number.isNaN(to.getTime())) { err.textContent = 'From and To must be days.'; return; }
    if (to < from) { err.textContent = `To (${f.to.value}) is before From (${f.from.value}).`; return; }
    const end = new Date(to.getTime() + 86400000); // the To day is included
    const p = new URLSearchParams({ from: from.toISOString(), to: end.toISOString(), limit: '500' });
    for (const k of ['owner', 'rig', 'status']) if (f[k].value.trim()) p.set(k, f[k].value.trim());
    const runs = [];
    let cursor = null;
    try {
      do {
        if (cursor) p.set('cursor', cursor);
        const page = await get('/api/v1/experiments?' + p);
        runs.push(...page.items);
        cursor = page.next_cursor;
      } while (cursor && runs.length < MAX);
    } catch (e) { err.textContent = say(e); return; }
    const bookings = f.group.value === 'booking'
      ? (await get(`/api/v1/bookings?from=${from.toISOString()}&to=${end.toISOString()}`).catch(() => ({ items: [] }))).items
      : [];
    draw(runs, bookings, cursor != null);
  };

  // The booked slot a run fell in: the slot of its owner on its rig that covers its start.
  const slotOf = (e, bookings) => bookings.find((b) => b.kind === 'slot' && b.user === e.owner && b.rig === e.rig
    && Date.parse(b.start) <= Date.parse(e.created_at) && Date.parse(e.created_at) < Date.parse(b.end));

  const draw = (runs, bookings, more) => {
    const by = f.group.value;
    const key = (e) => {
      if (by === 'student') return e.owner;
      if (by === 'day') return day(new Date(e.created_at));
      const b = slotOf(e, bookings);
      return b ? `${b.user} on ${b.rig}, ${when(b.start)}` : `${e.owner}: outside a booked slot`;
    };
    const groups = new Map();
    for (const e of runs) { const k = key(e); if (!groups.has(k)) groups.set(k, []); groups.get(k).push(e); }
    const sorted = [...groups.entries()].sort(([a], [b]) => (by === 'day' ? b.localeCompare(a) : a.localeCompare(b)));
    const cols = 8 + METRICS.length;
    const head = `<thead><tr><th scope="col">#</th><th scope="col">Student</th><th scope="col">When</th><th scope="col">Rig</th>
      <th scope="col">Status</th><th scope="col">Controller</th><th scope="col">Payload</th><th scope="col">Kc, Df</th>
      ${METRICS.map(([, h]) => `<th scope="col">${h}</th>`).join('')}</tr></thead>`;
    const body = sorted.map(([k, list]) => {
      const ok = list.filter((e) => e.metrics && e.metrics.settling_time_s != null);
      const best = ok.length ? Math.min(...ok.map((e) => e.metrics.settling_time_s)) : null;
      return `<tbody><tr class="group"><th scope="rowgroup" colspan="${cols}">${esc(k)}: ${list.length} run${list.length === 1 ? '' : 's'}${best != null ? `, fastest settling ${fmt(best, 3)} s` : ''}</th></tr>
        ${list.map((e) => {
          const m = e.metrics || {}, g = e.request.gains;
          return `<tr><td><a href="/experiments/${e.id}">${e.id}</a></td><td>${esc(e.owner)}</td><td>${esc(when(e.created_at))}</td><td>${esc(e.rig)}</td>
            <td><span class="badge st-${esc(e.status)}">${esc(e.status)}</span></td><td>${esc(e.request.controller)}</td><td>${fmt(e.request.payload.mass_kg, 2)} kg</td>
            <td>${fmt(g.kc, 3)}, ${fmt(g.df, 3)}</td>${METRICS.map(([mk, , d]) => `<td>${fmt(m[mk], d)}</td>`).join('')}</tr>`;
        }).join('')}</tbody>`;
    }).join('');
    root.querySelector('#runs').innerHTML = `<caption class="sr-only">Experiments of the class</caption>${head}${body}`;
    root.querySelector('#count').textContent = runs.length === 0 ? 'No runs in this range.'
      : `${runs.length} ${f.status.value ? f.status.value + ' ' : ''}run${runs.length === 1 ? '' : 's'} in ${groups.size} group${groups.size === 1 ? '' : 's'}${more ? ` (the first ${MAX}: narrow the range for the rest)` : ''}`;
    const a = root.querySelector('#csv');
    if (a.href) URL.revokeObjectURL(a.href);
    a.href = URL.createObjectURL(new Blob([csv(sorted)], { type: 'text/csv' }));
    // The file says what it holds: the range and every filter.
    const tag = ['owner', 'rig', 'status'].map((k) => f[k].value.trim()).filter(Boolean).map((v) => v.replace(/[^A-Za-z0-9_-]/g, '')).join('-');
    a.setAttribute('download', `class-runs-${f.from.value}-to-${f.to.value}${tag ? '-' + tag : ''}-by-${by}.csv`);
  };

  f.onsubmit = (e) => {
    e.preventDefault();
    const p = new URLSearchParams();
    for (const k of ['from', 'to', 'owner', 'rig', 'status', 'group']) if (f[k].value.trim()) p.set(k, f[k].value.trim());
    history.replaceState(null, '', '/class?' + p);
    load();
  };
  await load();
  return () => { const a = root.querySelector('#csv'); if (a && a.href) URL.revokeObjectURL(a.href); };
}

/// The table as CSV: one row per run, its group first, times in UTC (RFC 3339) so a
/// spreadsheet sorts them, every metric and gain; no comment line, so it opens as is.
function csv(groups) {
  const cols = ['group', 'id', 'owner', 'created_at', 'rig', 'status', 'error', 'controller', 'plant', 'pacing', 'payload_kg', 'duration_s', 'seed',
    'alpha', 'alpha_hat', 'beta', 'kc', 'df', 'settling_time_s', 'overshoot_pct', 'steady_state_error_m_rad', 'steady_state_error_t_rad',
    'residual_vibration_rms_rad', 'peak_gamma_c_nm', 'peak_voltage_v', 'saturated_s'];
  const cell = (v) => {
    if (v === null || v === undefined) return '';
    let s = String(v);
    // A text cell that a spreadsheet would run as a formula is quoted as text.
    if (typeof v === 'string' && /^[=+\-@\t\r]/.test(s) && Number.isNaN(Number(s))) s = "'" + s;
    return /[",\n\r]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
  };
  const lines = [cols.join(',')];
  for (const [k, list] of groups) {
    for (const e of list) {
      const r = e.request, g = r.gains, m = e.metrics || {};
      const plant = typeof r.plant === 'string' ? r.plant : `model ${r.plant.identified}`;
      lines.push([k, e.id, e.owner, e.created_at, e.rig, e.status, e.error, r.controller, plant, r.pacing, r.payload.mass_kg, r.duration_s, r.seed,
        g.alpha, g.alpha_hat, g.beta, g.kc, g.df, ...cols.slice(18).map((c) => m[c])].map(cell).join(','));
    }
  }
  return lines.join('\n') + '\n';
}
