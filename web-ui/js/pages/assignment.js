// One assignment (/assignments/N): what to do, how it is graded, the student's runs with
// each criterion met or not; for the course's instructors, the class's best scores.
import { get, post, esc, fmt, when, say } from '../api.js';
import { criterionText, metricName } from './courses.js';

export async function render(root, [id]) {
  const a = await get(`/api/v1/assignments/${id}`);
  const teaches = a.my_role !== 'student';
  const fixed = Object.entries(a.task).map(([k, v]) => `<li><code>${esc(k)}</code> = <code>${esc(JSON.stringify(v))}</code></li>`).join('');
  root.innerHTML = `<h1>${esc(a.title)}</h1>
    <p><a href="/courses/${a.course_id}">Back to the course</a>${a.due_at ? ` · due ${esc(when(a.due_at))}` : ''}${a.in_gradebook ? ' · scores go to your LMS gradebook' : ''}</p>
    ${a.instructions ? `<p>${esc(a.instructions)}</p>` : ''}
    <div class="grid2"><section class="card"><h2>Graded on</h2><ul>${a.criteria.map((c) => `<li>${esc(criterionText(c))}: ${c.points} points</li>`).join('')}</ul>
      <p>Out of ${a.max_score}. Your best: <b id="best">${a.my_best === null ? 'no score yet' : fmt(a.my_best, 1)}</b>.</p></section>
    <section class="card"><h2>The experiment</h2><p>Fixed by the assignment:</p><ul>${fixed}</ul>
      <form id="run"><p class="muted">You set: ${a.student_fields.map(esc).join(', ') || 'nothing'} (empty: the paper's value); everything else is the assignment's or the default.</p><div class="fields" ${a.student_fields.includes('gains') ? '' : 'hidden'}>
      <label>IRC gain Kc<input name="kc" type="number" step="any" min="0" max="100" placeholder="paper"></label>
      <label>Feed-through Df (N m/rad)<input name="df" type="number" step="any" min="0" max="100" placeholder="paper"></label>
      <label>Inner-loop α (s)<input name="alpha" type="number" step="any" min="0.002" max="0.1" placeholder="paper"></label>
      </div><div class="fields" ${a.student_fields.includes('seed') ? '' : 'hidden'}><label>Seed<input name="seed" type="number" min="0" step="1" value="1"></label></div>
      <p class="err" id="err" role="alert"></p><button class="primary" type="submit">Run it</button> <span id="said" role="status" aria-live="polite"></span></form></section></div>
    <section class="card"><h2>Your runs</h2><div id="mine"></div></section>
    ${teaches ? '<section class="card"><h2>The class</h2><div id="class">Loading…</div></section>' : ''}`;
  const mine = (runs) => {
    root.querySelector('#mine').innerHTML = runs.length ? `<table><thead><tr><th scope="col">Run</th><th scope="col">Status</th><th scope="col">Score</th><th scope="col">Criteria</th>${a.in_gradebook ? '<th scope="col">LMS gradebook</th>' : ''}</tr></thead><tbody>
      ${runs.map((r) => `<tr><td><a href="/experiments/${r.experiment_id}">#${r.experiment_id}</a></td><td>${esc(r.status)}</td>
        <td>${r.score === null ? 'when it ends' : `${fmt(r.score, 1)} / ${fmt(r.max_score, 1)}`}</td>
        <td>${r.detail ? r.detail.criteria.map((c) => `${c.met ? '✔' : '✘'} ${esc(metricName(c.metric))}: ${c.value === null ? 'none' : fmt(c.value, 4)}`).join('<br>') : '–'}</td>
        ${a.in_gradebook ? `<td>${r.posted_at ? 'posted' : r.post_error ? `<span class="bad">${esc(r.post_error)}</span>` : '–'}</td>` : ''}</tr>`).join('')}</tbody></table>` : '<p>No run yet.</p>';
  };
  mine(a.my_runs);
  const f = root.querySelector('#run');
  f.onsubmit = async (e) => {
    e.preventDefault();
    const gains = {};
    for (const k of ['kc', 'df', 'alpha']) if (f[k].value !== '') gains[k] = Number(f[k].value);
    const body = {};
    if (a.student_fields.includes('seed')) body.seed = Number(f.seed.value || 1);
    if (a.student_fields.includes('gains') && Object.keys(gains).length) body.gains = gains;
    try {
      const r = await post(`/api/v1/assignments/${id}/runs`, body);
      root.querySelector('#said').innerHTML = `Run <a href="/experiments/${r.id}">#${r.id}</a> queued; it is scored when it ends.`;
      const poll = async () => {
        const now = await get(`/api/v1/assignments/${id}`);
        mine(now.my_runs);
        root.querySelector('#best').textContent = now.my_best === null ? 'no score yet' : fmt(now.my_best, 1);
        if (now.my_runs.some((x) => x.experiment_id === r.id && x.score === null)) setTimeout(poll, 1000);
      };
      setTimeout(poll, 1000);
    } catch (err) { root.querySelector('#err').textContent = say(err); }
  };
  if (teaches) {
    const s = await get(`/api/v1/assignments/${id}/scores`);
    root.querySelector('#class').innerHTML = `<table><thead><tr><th scope="col">Student</th><th scope="col">Best</th><th scope="col">Runs</th></tr></thead><tbody>
      ${s.standings.map((x) => `<tr><td>${esc(x.user)}</td><td>${x.best === null ? '–' : `${fmt(x.best, 1)} / ${fmt(x.max_score, 1)}`}${x.best_run ? ` (<a href="/experiments/${x.best_run}">#${x.best_run}</a>)` : ''}</td><td>${x.runs}</td></tr>`).join('')}</tbody></table>`;
  }
}
