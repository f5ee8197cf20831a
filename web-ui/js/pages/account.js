// Your account: change your password. A reset or roster link opens a session in which the
// password is chosen without the old one (`must_set_password`); the shell sends such a
// session here before any other page.
import { api, esc } from '../api.js';
import { navigate, refreshWho } from '../app.js';

export async function render(root, _, ctx) {
  const first = !!(ctx.me && ctx.me.must_set_password);
  root.innerHTML = `
    <h1>${first ? 'Choose your password' : 'Your account'}</h1>
    <p>${esc(ctx.me.name)} (${esc(ctx.me.role)})</p>
    ${first ? '<p>You came in with a one-time link. Choose a password to log in with from now on.</p>' : ''}
    <form id="pw" class="card narrow">
      ${first ? '' : '<label>Present password <input name="current" type="password" autocomplete="current-password" required></label>'}
      <label>New password <input name="new" type="password" autocomplete="new-password" minlength="8" maxlength="1024" required></label>
      <label>New password again <input name="again" type="password" autocomplete="new-password" minlength="8" maxlength="1024" required></label>
      <p class="small muted">At least 8 characters. Your other browser sessions end; API tokens keep working.</p>
      <p class="err" id="err" role="alert"></p>
      <button class="primary" type="submit">Set password</button>
    </form>`;
  const f = root.querySelector('#pw');
  (f.current || f.new).focus();
  f.onsubmit = async (e) => {
    e.preventDefault();
    const err = root.querySelector('#err');
    if (f.new.value !== f.again.value) { err.textContent = 'The two new passwords differ.'; f.again.focus(); return; }
    try {
      await api('PUT', '/api/v1/auth/password', { current: f.current ? f.current.value : null, new: f.new.value });
      await refreshWho();
      ctx.banner('Password changed.');
      if (first) navigate('/', true); else f.reset();
    } catch (ex) {
      err.textContent = ex.message;
    }
  };
}
