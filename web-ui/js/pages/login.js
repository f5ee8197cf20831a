import { get, post, esc } from '../api.js';
import { navigate, refreshWho } from '../app.js';

// The login: the university's single sign-on when the gateway has one ([sso]), and the
// local name and password unless the config turned them off.
export async function render(root) {
  let m = { password: true, sso: null };
  try { m = await get('/api/v1/auth/methods'); } catch { /* an older gateway: password only */ }
  root.innerHTML = `
    <h1>Log in</h1>
    ${m.sso ? `<p class="card narrow"><a class="button primary" id="sso" href="${esc(m.sso.login_url)}">Sign in with ${esc(m.sso.name)}</a></p>` : ''}
    ${m.password ? `<form id="f" class="card narrow">
      ${m.sso ? '<p class="muted">Or with a local account:</p>' : ''}
      <label>User name <input name="username" autocomplete="username" required></label>
      <label>Password <input name="password" type="password" autocomplete="current-password" required></label>
      <p class="err" id="err" role="alert"></p>
      <button class="${m.sso ? '' : 'primary'}" type="submit">Log in</button>
    </form>` : ''}`;
  const f = root.querySelector('#f');
  if (!f) return;
  if (!m.sso) f.username.focus();
  f.onsubmit = async (e) => {
    e.preventDefault();
    try {
      await post('/api/v1/auth/login', { username: f.username.value, password: f.password.value });
      await refreshWho();
      const next = new URLSearchParams(location.search).get('next');
      navigate(next && next.startsWith('/') && !next.startsWith('//') ? next : '/', true);
    } catch (err) {
      root.querySelector('#err').innerHTML = esc(err.message);
    }
  };
}
