// The HTTP API as the pages use it: same-origin fetch with the session cookie, JSON in and
// out, and problem+json errors turned into `ApiError` (status, detail, field).

export class ApiError extends Error {
  constructor(status, problem) {
    super(humane(problem.detail || `HTTP ${status}`));
    this.status = status;
    this.field = problem.field || null;
    this.problem = problem;
  }
}

export async function api(method, path, body, headers = {}) {
  const init = { method, credentials: 'same-origin', headers: { ...headers } };
  if (body !== undefined) {
    init.headers['content-type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let r;
  try {
    r = await fetch(path, init);
  } catch (e) {
    throw new ApiError(0, { detail: 'the gateway cannot be reached (offline?)' });
  }
  if (r.status === 204) return null;
  const type = r.headers.get('content-type') || '';
  const data = type.includes('json') ? await r.json() : await r.text();
  if (!r.ok) {
    if (r.status === 401 && !path.startsWith('/api/v1/auth/')) {
      location.assign('/login?next=' + encodeURIComponent(location.pathname + location.search));
    }
    throw new ApiError(r.status, typeof data === 'object' ? data : { detail: String(data) });
  }
  return data;
}

export const get = (p) => api('GET', p);
export const post = (p, b, h) => api('POST', p, b, h);

// Formatting helpers shared by the pages.
export const fmt = (v, d = 3) => (v === null || v === undefined || Number.isNaN(v)) ? '–' : Number(v).toFixed(d);
export function esc(s) {
  return String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
}
// Times as people read them: the browser's local time with its zone ("23 Dec 2026, 14:05
// CET"), never a raw UTC stamp. `humane` rewrites the stamps inside a server's message.
// (Intl refuses dateStyle/timeStyle together with timeZoneName: the parts are named.)
const ZONED = { year: 'numeric', month: 'short', day: 'numeric', hour: '2-digit', minute: '2-digit', timeZoneName: 'short' };
export function when(iso, opts = ZONED) {
  const t = Date.parse(iso);
  return Number.isNaN(t) ? String(iso ?? '') : new Date(t).toLocaleString(undefined, opts);
}
/// A clock time with the zone, for times of today ("14:05 CET").
export const clock = (iso) => when(iso, { hour: '2-digit', minute: '2-digit', timeZoneName: 'short' });
const STAMP = /\b\d{4}-\d{2}-\d{2}T\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?(?:Z|[+-]\d{2}:\d{2})/g;
// "(GET /api/v1/bookings?rig=sim)" and the like are for scripts; people read the rest.
const API_REF = /\s*\((?:see )?(?:GET|POST|PUT|PATCH|DELETE) \/api\/[^)]*\)/g;
export function humane(text) {
  return String(text ?? '').replace(API_REF, '').replace(STAMP, (m) => when(m));
}
/// An error as a page shows it: the field it names first, once.
export function say(e) {
  const m = e && e.message ? e.message : String(e);
  return e && e.field && !m.startsWith(e.field) ? `${e.field}: ${m}` : m;
}
export function ago(iso) {
  if (!iso) return '';
  const s = (Date.now() - Date.parse(iso)) / 1000;
  if (s < 60) return `${Math.round(s)} s ago`;
  if (s < 3600) return `${Math.round(s / 60)} min ago`;
  return when(iso);
}
export function countdown(iso) {
  const s = Math.max(0, Math.round((Date.parse(iso) - Date.now()) / 1000));
  const m = Math.floor(s / 60);
  return `${m}:${String(s % 60).padStart(2, '0')}`;
}
