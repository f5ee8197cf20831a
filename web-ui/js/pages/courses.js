// Courses: the caller's courses (/courses) and one course (/courses/N): its assignments, and
// for its instructors the members, the roster from the LMS and a new assignment graded from
// a run's metrics. A course launched from an LMS says so; its grades go back there.
import { get, post, api, esc, when, say } from '../api.js';

const METRICS = {
  settling_time_s: 'Settling time (s)', overshoot_pct: 'Overshoot (%)', steady_state_error_m_rad: 'Steady hub error (rad)',
  steady_state_error_t_rad: 'Steady tip error (rad)', residual_vibration_rms_rad: 'Residual vibration RMS (rad)',
  peak_gamma_c_nm: 'Peak coupling torque (N m)', peak_voltage_v: 'Peak voltage (V)', saturated_s: 'Time saturated (s)',
};
export const metricName = (m) => METRICS[m] || m;
export const criterionText = (c) => `${metricName(c.metric)} ${c.max !== undefined && c.max !== null ? '≤ ' + c.max : ''}${c.min !== undefined && c.min !== null ? ' ≥ ' + c.min : ''}`;

export async function render(root, [id], ctx) {
  if (!id) return list(root, ctx);
  return course(root, Number(id), ctx);
}

async function list(root, ctx) {
  const staff = ctx.me.role !== 'student';
  root.innerHTML = `<h1>Courses</h1><div id="list" class="card">Loading…</div>
    ${staff ? `<form id="new" class="card"><h2>New course</h2><div class="fields">
      <label>Title<input name="title" required maxlength="200"></label>
      <label>Rigs (comma-separated; empty: every rig)<input name="rigs" placeholder="sim"></label>
      <label>Longest slot (min)<input name="max_slot" type="number" min="1" max="10080" placeholder="the gateway's"></label>
      <label>Slots a week per student<input name="per_week" type="number" min="1" max="1000" placeholder="no limit"></label>
      </div><p class="err" id="err" role="alert"></p><button class="primary" type="submit">Make the course</button></form>` : ''}`;
  const courses = await get('/api/v1/courses');
  root.querySelector('#list').innerHTML = courses.length
    ? `<ul>${courses.map((c) => `<li><a href="/courses/${c.id}">${esc(c.title)}</a>${c.lti_platform ? ' <span class="muted">(from the LMS)</span>' : ''}</li>`).join('')}</ul>`
    : '<p>You are in no course yet. A course appears here when your LMS opens the lab, or when an instructor adds you.</p>';
  const f = root.querySelector('#new');
  if (f) f.onsubmit = async (e) => {
    e.preventDefault();
    const policy = {};
    if (f.max_slot.value) policy.max_slot_s = Number(f.max_slot.value) * 60;
    if (f.per_week.value) policy.max_per_week = Number(f.per_week.value);
    const rigs = f.rigs.value.split(',').map((s) => s.trim()).filter(Boolean);
    try {
      const c = await post('/api/v1/courses', { title: f.title.value, ...(rigs.length ? { rigs } : {}), policy });
      location.assign(`/courses/${c.id}`);
    } catch (err) { root.querySelector('#err').textContent = say(err); }
  };
}

function policyText(p) {
  const parts = [];
  if (p.max_slot_s) parts.push(`slots up to ${Math.round(p.max_slot_s / 60)} min`);
  if (p.min_slot_s) parts.push(`at least ${Math.round(p.min_slot_s / 60)} min`);
  if (p.horizon_days) parts.push(`booked up to ${p.horizon_days} days ahead`);
  if (p.max_upcoming) parts.push(`${p.max_upcoming} upcoming slots at most`);
  if (p.max_per_week) parts.push(`${p.max_per_week} slot${p.max_per_week > 1 ? 's' : ''} a week`);
  return parts.length ? parts.join(', ') : "the lab's usual booking rules";
}

async function course(root, id, ctx) {
  const c = await get(`/api/v1/courses/${id}`);
  const teaches = c.my_role !== 'student';
  root.innerHTML = `<h1>${esc(c.title)}</h1>
    <p class="muted">Your role: ${esc(c.my_role)}. Rigs: ${c.rigs ? c.rigs.map(esc).join(', ') : 'every rig'}. Booking: ${esc(policyText(c.policy))}.
    ${c.lti_platform ? 'Launched from your LMS: scores go to its gradebook.' : ''}</p>
    <section class="card"><h2>Assignments</h2>${c.assignments.length ? `<table><thead><tr><th scope="col">Assignment</th><th scope="col">Criteria</th><th scope="col">Points</th><th scope="col">Due</th><th scope="col">In the gradebook</th></tr></thead><tbody>
      ${c.assignments.map((a) => `<tr><td><a href="/assignments/${a.id}">${esc(a.title)}</a></td><td>${a.criteria.map((k) => esc(criterionText(k))).join('<br>')}</td>
        <td>${a.criteria.reduce((s, k) => s + k.points, 0)}</td><td>${a.due_at ? esc(when(a.due_at)) : '–'}</td><td>${a.in_gradebook ? 'yes' : 'no'}</td></tr>`).join('')}</tbody></table>`
      : '<p>No assignment yet.</p>'}</section>
    ${teaches ? `<section class="card" id="members"><h2>Members</h2><p class="row">${c.roster_from_lms ? '<button id="sync">Bring the roster from the LMS</button>' : ''}
      <span id="sync-said" role="status" aria-live="polite"></span></p><div id="mlist">Loading…</div>
      <form id="add" class="row"><label>User name <input name="name" required></label> <label>Role <select name="role"><option>student</option><option>instructor</option></select></label>
      <button type="submit">Add</button></form><p class="err" id="merr" role="alert"></p></section>
      <form id="assign" class="card"><h2>New assignment</h2>
      <p class="muted">The experiment the students run (the fields it fixes, as in the API's experiment request) and the criteria on the run's metrics. Students choose the rest (their gains).</p>
      <div class="fields"><label>Title<input name="title" required maxlength="200"></label>
      <label>Rig<input name="rig" required value="${esc((c.rigs || ['sim'])[0])}"></label>
      <label>Payload (kg)<input name="mass" type="number" step="0.01" min="0" max="0.3" value="0.1"></label>
      <label>Duration (s)<input name="duration" type="number" step="0.1" min="0.1" max="600" value="5"></label>
      <label>Due (optional)<input name="due" type="datetime-local"></label></div>
      <label>Instructions<textarea name="instructions" rows="2" maxlength="5000"></textarea></label>
      <fieldset><legend>Criteria (a run earns a criterion's points when it meets it)</legend><div id="crit"></div>
      <button type="button" id="more">Add a criterion</button></fieldset>
      <p class="err" id="aerr" role="alert"></p><button class="primary" type="submit">Place the assignment</button></form>` : ''}`;
  if (!teaches) return;
  const members = async () => {
    const ms = await get(`/api/v1/courses/${id}/members`);
    root.querySelector('#mlist').innerHTML = `<table><thead><tr><th scope="col">Name</th><th scope="col">Role</th><th scope="col">From</th></tr></thead><tbody>
      ${ms.map((m) => `<tr><td>${esc(m.name)}</td><td>${esc(m.role)}</td><td>${m.source === 'lti' ? 'the LMS' : 'added here'}</td></tr>`).join('')}</tbody></table>`;
  };
  await members();
  const sync = root.querySelector('#sync');
  if (sync) sync.onclick = async () => {
    const said = root.querySelector('#sync-said');
    try { const r = await post(`/api/v1/courses/${id}/roster/sync`); said.textContent = `${r.enrolled} in the course, ${r.removed} taken out.`; await members(); }
    catch (e) { said.textContent = say(e); }
  };
  const add = root.querySelector('#add');
  add.onsubmit = async (e) => {
    e.preventDefault();
    try { await api('PUT', `/api/v1/courses/${id}/members/${encodeURIComponent(add.name.value.trim())}`, { role: add.role.value }); add.reset(); await members(); }
    catch (err) { root.querySelector('#merr').textContent = say(err); }
  };
  const crit = root.querySelector('#crit');
  const row = (metric = 'overshoot_pct', max = '10', points = '50') => {
    const d = document.createElement('div');
    d.className = 'fields crit';
    d.innerHTML = `<label>Metric<select name="metric">${Object.entries(METRICS).map(([k, l]) => `<option value="${k}"${k === metric ? ' selected' : ''}>${esc(l)}</option>`).join('')}</select></label>
      <label>At most<input name="max" type="number" step="any" min="0" value="${max}"></label><label>Points<input name="points" type="number" step="any" min="0.01" max="1000" value="${points}"></label>`;
    crit.append(d);
  };
  row(); row('settling_time_s', '2', '50');
  root.querySelector('#more').onclick = () => row();
  const f = root.querySelector('#assign');
  f.onsubmit = async (e) => {
    e.preventDefault();
    const criteria = [...crit.querySelectorAll('.crit')].map((d) => ({
      metric: d.querySelector('[name=metric]').value, max: Number(d.querySelector('[name=max]').value), points: Number(d.querySelector('[name=points]').value),
    }));
    const body = { title: f.title.value, instructions: f.instructions.value, criteria,
      task: { rig: f.rig.value.trim(), payload: { mass_kg: Number(f.mass.value) }, duration_s: Number(f.duration.value) } };
    if (f.due.value) body.due_at = new Date(f.due.value).toISOString();
    try { const a = await post(`/api/v1/courses/${id}/assignments`, body); location.assign(`/assignments/${a.id}`); }
    catch (err) { root.querySelector('#aerr').textContent = say(err); }
  };
}
