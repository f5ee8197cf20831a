import { post, esc } from '../api.js';
import { navigate, refreshWho } from '../app.js';

export async function render(root) {
  root.innerHTML = `
    <h1>Log in</h1>
    <form id="f" class="card narrow">
      <label>User name <input name="username" autocomplete="username" required></label>
      <label>Password <input name="password" type="password" autocomplete="current-password" required></label>
      <p class="err" id="err" role="alert"></p>
      <button class="primary" type="submit">Log in</button>
    </form>`;
  const f = root.querySelector('#f');
  f.username.focus();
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
