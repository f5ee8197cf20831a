// The class list: instructors see every account; admins also add users (each gets a
// one-time login link to pass on), hand out reset links, disable and enable accounts, and
// remove them (their records go to another user or to an anonymous name).
import { get, post, api, esc } from '../api.js';

export async function render(root, _, ctx) {
  if (!ctx.me || ctx.me.role === 'student') { root.innerHTML = '<h1>Users</h1><p>The users page is for instructors and admins.</p>'; return; }
  const admin = ctx.me.role === 'admin';
  root.innerHTML = `<h1>Users</h1>
    ${admin ? `<form id="add" class="card row">
      <label class="inline">Name <input name="name" required maxlength="64" pattern="[A-Za-z0-9._-]+" size="14"></label>
      <label class="inline">Role <select name="role"><option>student</option><option>instructor</option><option>admin</option></select></label>
      <label class="inline">E-mail <input name="email" type="email" size="22"></label>
      <button class="primary">Add user</button></form>` : ''}
    <p id="link" class="card" hidden role="status"></p>
    <p class="err" id="err" role="alert"></p>
    <p class="small muted">For a whole class: <code>rig-gateway user import roster.csv</code> (README, "The admin's day").</p>
    <div class="scroll" tabindex="0"><table class="list" id="users"><caption class="small muted">Accounts</caption>
      <thead><tr><th scope="col">Name</th><th scope="col">Role</th><th scope="col">State</th><th scope="col">E-mail</th><th scope="col">Tokens</th><th scope="col">Created</th>${admin ? '<th scope="col">Actions</th>' : ''}</tr></thead>
      <tbody></tbody></table></div>`;
  const err = root.querySelector('#err');
  const showLink = (l, what) => {
    const p = root.querySelector('#link');
    p.hidden = false;
    p.innerHTML = `${esc(what)} <strong>${esc(l.name)}</strong>: pass on this one-time login link (24 h, works once): <code>${esc(l.login_url)}</code>`;
  };
  const draw = async () => {
    const users = await get('/api/v1/users');
    root.querySelector('#users tbody').innerHTML = users.map((u) => `<tr data-user="${esc(u.name)}">
      <td>${esc(u.name)}</td><td>${esc(u.role)}</td><td>${esc(u.state)}</td><td>${esc(u.email || '')}</td><td>${u.tokens}</td>
      <td>${esc(new Date(u.created_at).toLocaleDateString())}</td>
      ${admin ? `<td class="row"><button data-act="reset">Reset link</button>
        <button data-act="${u.state === 'disabled' ? 'enable' : 'disable'}">${u.state === 'disabled' ? 'Enable' : 'Disable'}</button>
        <button data-act="remove">Remove</button></td>` : ''}</tr>`).join('');
  };
  if (admin) {
    const f = root.querySelector('#add');
    f.onsubmit = async (e) => {
      e.preventDefault(); err.textContent = '';
      try {
        const l = await post('/api/v1/users', { name: f.name.value, role: f.role.value, email: f.email.value || null });
        showLink(l, 'Added');
        f.reset();
        await draw();
      } catch (ex) { err.textContent = ex.message; }
    };
    root.querySelector('#users').onclick = async (e) => {
      const b = e.target.closest('button[data-act]'); if (!b) return;
      const name = b.closest('tr').dataset.user; err.textContent = '';
      const path = `/api/v1/users/${encodeURIComponent(name)}`;
      try {
        if (b.dataset.act === 'reset') {
          if (!confirm(`Reset ${name}? Their password stops working until they use the new link.`)) return;
          showLink(await post(path + '/reset'), 'Reset');
        } else if (b.dataset.act === 'disable' || b.dataset.act === 'enable') {
          await api('PATCH', path, { disabled: b.dataset.act === 'disable' });
        } else if (b.dataset.act === 'remove') {
          const heir = prompt(`Remove ${name}. Who keeps their experiments? Type a user name, or leave empty to keep them anonymously.`, '');
          if (heir === null) return;
          const q = heir.trim() ? `records_to=${encodeURIComponent(heir.trim())}` : 'anonymise=true';
          const r = await api('DELETE', `${path}?${q}`);
          ctx.banner(`${name} removed; ${r.experiments} experiments now belong to ${r.heir}.`);
        }
        await draw();
      } catch (ex) { err.textContent = ex.message; }
    };
  }
  await draw();
}
