// Bookings: a week calendar of one rig (everyone sees when it is taken; only the holder and
// staff see by whom), and the form to book, with your own bookings to extend or cancel.
// Times are shown and entered in the browser's time zone and sent as RFC 3339 (UTC).
import { get, post, api, esc, when, clock, say } from '../api.js';

const DAY = 86400000, HOUR_PX = 20;
const pad = (n) => String(n).padStart(2, '0');
const dateStr = (d) => `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}`;
const timeStr = (d) => `${pad(d.getHours())}:${pad(d.getMinutes())}`;
function monday(d) { const m = new Date(d); m.setHours(0, 0, 0, 0); m.setDate(m.getDate() - ((m.getDay() + 6) % 7)); return m; }

export async function render(root, _, ctx) {
  const rigs = await get('/api/v1/rigs');
  const staff = ctx.me && ctx.me.role !== 'student';
  const q = new URLSearchParams(location.search);
  let rig = q.get('rig') || rigs[0]?.id;
  let week = monday(new Date());
  const now = new Date(Date.now() + 5 * 60000); now.setSeconds(0, 0);
  const later = new Date(now.getTime() + 30 * 60000);
  root.innerHTML = `
    <h1>Bookings</h1>
    <div class="row"><label class="inline">Rig <select id="rig">${rigs.map((r) => `<option${r.id === rig ? ' selected' : ''}>${esc(r.id)}</option>`).join('')}</select></label>
      <button id="prev" aria-label="Previous week">◀</button><strong id="wk"></strong><button id="next" aria-label="Next week">▶</button><button id="today">This week</button>
      <span class="muted small">Times in ${esc(Intl.DateTimeFormat().resolvedOptions().timeZone)}</span></div>
    <div class="cal-wrap"><div class="cal" id="cal" role="region" aria-label="Week calendar"></div></div>
    <p class="small legend" aria-hidden="true"><span class="key mine"></span> your slots <span class="key"></span> others' slots <span class="key maintenance"></span> maintenance (the rig is blocked)</p>
    <div class="grid">
    <form id="book" class="card" novalidate><h2>Book a slot</h2><div class="fields">
      <label>Day<input type="date" name="day" value="${dateStr(now)}" required></label>
      <label>From<input type="time" name="from" value="${timeStr(now)}" required></label>
      <label>To<input type="time" name="to" value="${timeStr(later)}" required></label>
      ${staff ? `<label>For user<input name="user" placeholder="(yourself)" autocomplete="off"></label>
      <label>Kind<select name="kind"><option value="slot">slot</option><option value="maintenance">maintenance (block the rig)</option></select></label>
      <label>Note<input name="note" autocomplete="off"></label>` : ''}
    </div><p class="err" id="err" role="alert"></p><button class="primary">Book</button> <span id="ok" class="ok" role="status"></span></form>
    <section class="card"><h2>Your bookings</h2><ul id="mine"></ul>
      <h3 class="small">Past sessions</h3><ul id="past" class="small"></ul>
      <p class="small"><button id="ics">Calendar feed address</button> <a href="/api/v1/calendar.ics" download="bookings.ics">Download .ics</a></p><p id="feed" class="small muted"></p></section>
    </div>`;
  const $ = (s) => root.querySelector(s);
  const draw = async () => {
    const from = week, to = new Date(week.getTime() + 7 * DAY);
    $('#wk').textContent = `${from.toLocaleDateString()} – ${new Date(to.getTime() - DAY).toLocaleDateString()}`;
    const [page, mine] = await Promise.all([
      get(`/api/v1/bookings?rig=${encodeURIComponent(rig)}&from=${from.toISOString()}&to=${to.toISOString()}`),
      get('/api/v1/bookings?mine=true')]);
    const cal = $('#cal');
    let html = '<div class="head"></div>';
    for (let d = 0; d < 7; d++) { const day = new Date(from.getTime() + d * DAY); html += `<div class="head">${day.toLocaleDateString(undefined, { weekday: 'short', day: 'numeric' })}</div>`; }
    html += '<div class="hours">' + Array.from({ length: 24 }, (_, h) => `<div class="hour">${pad(h)}</div>`).join('') + '</div>';
    for (let d = 0; d < 7; d++) html += `<div class="day" data-day="${d}">${Array.from({ length: 24 }, (_, h) => `<div class="hour" data-h="${h}"></div>`).join('')}</div>`;
    cal.innerHTML = html;
    const days = cal.querySelectorAll('.day');
    for (const b of page.items) {
      if (b.status === 'cancelled') continue;
      for (let d = 0; d < 7; d++) {
        const ds = new Date(from); ds.setDate(ds.getDate() + d);
        const de = new Date(ds); de.setDate(de.getDate() + 1);
        const s = Math.max(Date.parse(b.start), ds.getTime()), e = Math.min(Date.parse(b.end), de.getTime());
        if (s >= e) continue;
        const el = document.createElement('div');
        el.className = 'slot' + (b.yours ? ' mine' : '') + (b.kind === 'maintenance' ? ' maintenance' : '');
        el.style.top = ((s - ds.getTime()) / 3600000 * HOUR_PX) + 'px';
        el.style.height = Math.max(3, (e - s) / 3600000 * HOUR_PX) + 'px';
        el.title = `${when(b.start)} – ${clock(b.end)} ${b.kind}${b.user ? ' · ' + b.user : ''}`;
        el.textContent = b.yours ? 'you' : (b.kind === 'maintenance' ? 'maint.' : (b.user || 'booked'));
        days[d].append(el);
      }
    }
    const past = mine.items.filter((b) => b.status === 'ended' && b.kind !== 'maintenance').slice(0, 5);
    $('#past').innerHTML = past.length === 0 ? '<li class="muted">None yet.</li>' : past.map((b) => `<li>${esc(b.rig)} ${when(b.start)} <span class="badge">${esc(b.status)}</span>
      <a href="/api/v1/bookings/${b.id}/samples?format=mcap" download="session-${b.id}.mcap">Download the session (MCAP)</a></li>`).join('');
    const up = mine.items.filter((b) => b.status === 'upcoming' || b.status === 'active');
    $('#mine').innerHTML = up.length === 0 ? '<li class="muted">None.</li>' : up.map((b) => `<li data-id="${b.id}">${esc(b.rig)} ${when(b.start)} – ${clock(b.end)} <span class="badge">${esc(b.status)}</span>
      <button data-act="extend" aria-label="+15 min: extend booking ${b.id}">+15 min</button> <button data-act="cancel" aria-label="Cancel booking ${b.id}">Cancel</button></li>`).join('');
  };
  const safeDraw = () => draw().catch((e) => ctx.banner(e.message, true));
  await draw();
  $('#rig').onchange = (e) => { rig = e.target.value; safeDraw(); };
  $('#prev').onclick = () => { week = new Date(week.getTime() - 7 * DAY); safeDraw(); };
  $('#next').onclick = () => { week = new Date(week.getTime() + 7 * DAY); safeDraw(); };
  $('#today').onclick = () => { week = monday(new Date()); safeDraw(); };
  $('#cal').addEventListener('click', (e) => {
    const h = e.target.closest('.hour[data-h]'); if (!h) return;
    const day = new Date(week.getTime() + Number(h.parentElement.dataset.day) * DAY);
    const f = $('#book'); f.day.value = dateStr(day); f.from.value = `${pad(h.dataset.h)}:00`; f.to.value = `${pad((Number(h.dataset.h) + 1) % 24)}:00`; f.from.focus();
  });
  $('#book').onsubmit = async (ev) => {
    ev.preventDefault();
    const f = ev.target; $('#err').textContent = ''; $('#ok').textContent = '';
    const start = new Date(`${f.day.value}T${f.from.value}`);
    const end = new Date(`${f.day.value}T${f.to.value}`);
    if (Number.isNaN(start.getTime()) || Number.isNaN(end.getTime())) { $('#err').textContent = 'Day, From and To: pick a day and two times'; return; }
    // A slot lies within one day: To after From (a slot over midnight is two bookings).
    if (end <= start) { $('#err').textContent = `To (${f.to.value}) must be after From (${f.from.value}) on the same day`; return; }
    const body = { rig, start: start.toISOString(), end: end.toISOString() };
    if (staff) { if (f.user.value.trim()) body.user = f.user.value.trim(); body.kind = f.kind.value; if (f.note.value.trim()) body.note = f.note.value.trim(); }
    try { const b = await post('/api/v1/bookings', body); $('#ok').textContent = `Booked (#${b.id}).`; await draw(); }
    catch (e) { $('#err').textContent = say(e); }
  };
  $('#mine').addEventListener('click', async (e) => {
    const btn = e.target.closest('button[data-act]'); if (!btn) return;
    const id = btn.closest('li').dataset.id;
    try {
      if (btn.dataset.act === 'cancel') await api('DELETE', `/api/v1/bookings/${id}`);
      else { const b = await get(`/api/v1/bookings/${id}`); await post(`/api/v1/bookings/${id}/extend`, { end: new Date(Date.parse(b.end) + 15 * 60000).toISOString() }); }
      await draw();
    } catch (err) { ctx.banner(err.message, true); }
  });
  $('#ics').onclick = async () => {
    try { const k = await post('/api/v1/auth/calendar-key'); $('#feed').innerHTML = `Subscribe to <code>${esc(k.url)}</code> in your calendar app (this address replaces any earlier one).`; }
    catch (e) { $('#feed').textContent = e.message; }
  };
  const timer = setInterval(safeDraw, 30000);
  return () => clearInterval(timer);
}
