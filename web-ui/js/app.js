// The dashboard's shell: who is signed in, the navigation, and a router over the History
// API so that every page has an address a bookmark can use (see README, "Dashboard").

import { get, post, esc } from './api.js';

const routes = [
  [/^\/$/, 'rigs'],
  [/^\/login$/, 'login'],
  [/^\/live\/([A-Za-z0-9_-]+)$/, 'live'],
  [/^\/experiments$/, 'results'],
  [/^\/experiments\/new$/, 'new'],
  [/^\/experiments\/(\d+)$/, 'detail'],
  [/^\/compare$/, 'compare'],
  [/^\/frf$/, 'frf'],
  [/^\/bookings$/, 'bookings'],
  [/^\/monitor$/, 'monitor'],
  [/^\/users$/, 'users'],
  [/^\/account$/, 'account'],
  [/^\/api-docs$/, 'apidocs'],
  [/^\/help$/, 'help'],
  [/^\/class$/, 'class'],
  [/^\/courses$/, 'courses'],
  [/^\/courses\/(\d+)$/, 'courses'],
  [/^\/assignments\/(\d+)$/, 'assignment'],
];

// Each page's section of /help (web-ui/js/pages/help.js; the browser test follows every link).
const HELP = [[/^\/$/, 'rigs'], [/^\/experiments\/new$/, 'new'], [/^\/experiments$/, 'results'], [/^\/experiments\/\d+$/, 'detail'],
  [/^\/live\//, 'live'], [/^\/compare$/, 'compare'], [/^\/frf$/, 'frf'], [/^\/bookings$/, 'bookings'], [/^\/monitor$/, 'monitor'],
  [/^\/class$/, 'class'], [/^\/courses/, 'courses'], [/^\/assignments\//, 'courses'], [/^\/users$/, 'users'], [/^\/account$/, 'account'], [/^\/api-docs$/, 'apidocs'], [/^\/login$/, 'login']];
const sectionFor = (path) => (HELP.find(([re]) => re.test(path)) || [null, 'start'])[1];

export const ctx = { me: null, banner };
let cleanup = null;

function banner(text, bad = false) {
  const b = document.getElementById('banner');
  b.textContent = text || '';
  b.className = bad ? 'bad' : '';
}

async function whoami() {
  try { ctx.me = await get('/api/v1/auth/me'); } catch { ctx.me = null; }
  const nav = document.getElementById('nav');
  const who = document.getElementById('who');
  nav.hidden = !ctx.me;
  for (const a of nav.querySelectorAll('[data-staff]')) a.hidden = !(ctx.me && ctx.me.role !== 'student');
  who.innerHTML = ctx.me ? `<a href="/account" title="Your account">${esc(ctx.me.name)} (${esc(ctx.me.role)})</a> <button id="logout">Log out</button>` : '';
  const lo = document.getElementById('logout');
  if (lo) lo.onclick = async () => { await post('/api/v1/auth/logout'); ctx.me = null; navigate('/login'); };
}

export async function navigate(path, replace = false, state = null) {
  if (replace) history.replaceState(state, '', path); else history.pushState(state, '', path);
  await render();
}

async function render() {
  if (cleanup) { try { cleanup(); } catch (e) { console.warn(e); } cleanup = null; }
  banner('');
  const path = location.pathname;
  const open = path === '/login' || path === '/help'; // readable before signing in
  if (!ctx.me && path !== '/login') await whoami();
  if (!ctx.me && !open) { history.replaceState(null, '', '/login?next=' + encodeURIComponent(path + location.search)); return render(); }
  // A reset or roster link's session: a password first, then the dashboard.
  if (ctx.me && ctx.me.must_set_password && path !== '/account') { history.replaceState(null, '', '/account'); return render(); }
  for (const a of document.querySelectorAll('#nav a')) {
    if (a.getAttribute('href') === path) a.setAttribute('aria-current', 'page'); else a.removeAttribute('aria-current');
  }
  // Every page's help: the header's link opens this page's section of /help.
  const help = document.getElementById('help-link');
  help.setAttribute('href', path === '/help' ? '/help' : '/help#' + sectionFor(path));
  if (path === '/help') help.setAttribute('aria-current', 'page'); else help.removeAttribute('aria-current');
  const main = document.getElementById('main');
  const hit = routes.map(([re, name]) => [path.match(re), name]).find(([m]) => m);
  if (!hit) { main.innerHTML = '<h1>Not found</h1><p><a href="/">Back to the rigs</a></p>'; return; }
  const [m, name] = hit;
  const mod = await import(`./pages/${name}.js`);
  main.innerHTML = '';
  try {
    cleanup = (await mod.render(main, m.slice(1), ctx)) || null;
  } catch (e) {
    main.innerHTML = `<h1>Error</h1><p class="bad">${esc(e.message)}</p>`;
  }
  document.title = (main.querySelector('h1')?.textContent || 'Dashboard') + ' · Flexible-arm lab';
}

document.addEventListener('click', (e) => {
  const a = e.target.closest('a');
  if (!a || a.target || a.hasAttribute('download') || e.ctrlKey || e.metaKey || e.shiftKey) return;
  const href = a.getAttribute('href');
  if (!href || !href.startsWith('/') || href.startsWith('/api/')) return;
  e.preventDefault();
  navigate(href);
});
window.addEventListener('popstate', render);
export const refreshWho = whoami;
render();
