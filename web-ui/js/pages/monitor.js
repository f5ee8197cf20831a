// The instructor's monitor: every rig with its state, holder, fault, queue and a live
// mini-plot (the 50 Hz min/max stream), and the controls: e-stop, clear the fault, set
// the payload, block the rig for maintenance, cancel today's bookings.
import { get, post, api, esc, fmt, countdown, clock, say } from '../api.js';
import { LiveSocket } from '../ws.js';
import { Ring, chart, dispose } from '../plot.js';

export async function render(root, _, ctx) {
  if (!ctx.me || ctx.me.role === 'student') { root.innerHTML = '<h1>Monitor</h1><p>The monitor is for instructors and admins.</p>'; return; }
  const rigs = await get('/api/v1/rigs');
  root.innerHTML = `<h1>Monitor</h1><div class="grid" id="mon">${rigs.map((r) => `
    <section class="card" data-rig="${esc(r.id)}" aria-labelledby="m-${esc(r.id)}">
      <h2 id="m-${esc(r.id)}">${esc(r.id)} <span class="badge">${esc(r.backend)}</span> <span class="conn status-stale small">connecting…</span></h2>
      <p class="state"></p><p class="lease small"></p><p class="queue small"></p>
      <div class="plot mini"></div>
      <div class="row"><button class="estop" data-act="estop">STOP</button><button data-act="clear">Clear fault</button></div>
      <form class="row payload"><label class="inline">Payload (kg)<input name="kg" type="number" step="0.05" min="0" max="0.3" value="${r.mounted_payload.mass_kg}" size="5"></label><button>Set</button></form>
      <form class="row block"><label class="inline">Block for (min)<input name="min" type="number" min="1" value="30" size="4"></label><button>Block rig</button></form>
      <h3 class="small">Today's bookings</h3><ul class="bookings small"></ul>
      <p class="err" role="alert"></p><p class="done ok small" role="status"></p>
    </section>`).join('')}</div>`;
  const cards = {};
  for (const r of rigs) {
    const el = root.querySelector(`section[data-rig="${CSS.escape(r.id)}"]`);
    const ring = new Ring(['x', 'tmin', 'tmax', 'mmin', 'mmax'], 500);
    const c = chart(el.querySelector('.mini'), 'θt and θm, last 10 s (min/max)', [
      { label: 'θt min', color: '#e15759', dash: [3, 2] }, { label: 'θt max', color: '#e15759' },
      { label: 'θm min', color: '#4e79a7', dash: [3, 2] }, { label: 'θm max', color: '#4e79a7' }],
      { height: 140, span: 10, spanEnd: true, xlabel: 's before now', ylabel: 'rad' });
    const card = { el, ring, chart: c, dirty: false };
    card.sock = new LiveSocket({ rig: r.id, rate_hz: 50, format: 'json', events: true }, (v) => {
      if (v.type === 'samples' && v.windows) {
        for (const w of v.windows) ring.push([w.tick * 0.002, w.min.theta_t ?? NaN, w.max.theta_t ?? NaN, w.min.theta_m, w.max.theta_m]);
        card.dirty = true;
      }
    }, (s) => {
      const b = el.querySelector('.conn');
      b.textContent = s === 'live' ? '● live' : 'not live'; b.className = 'conn small ' + (s === 'live' ? 'status-live' : 'status-stale');
      el.classList.toggle('stale', s !== 'live');
      if (s === 'live') ring.clear();
    });
    cards[r.id] = card;
  }
  window.__monitor = cards; // the browser test reads the mini-plots' scales
  let raf = 0;
  const frame = () => {
    raf = requestAnimationFrame(frame);
    // Time on the mini-plot: seconds before the newest sample, so it always spans 10 s.
    for (const c of Object.values(cards)) {
      if (!c.dirty) continue;
      c.dirty = false;
      const [x, ...ys] = c.ring.ordered();
      const newest = x.length ? x[x.length - 1] : 0;
      c.chart.setData([x.map((v) => v - newest), ...ys]);
    }
  };
  raf = requestAnimationFrame(frame);

  const draw = async () => {
    const day0 = new Date(); day0.setHours(0, 0, 0, 0);
    const [list, books] = await Promise.all([get('/api/v1/rigs'),
      get(`/api/v1/bookings?from=${day0.toISOString()}&to=${new Date(day0.getTime() + 86400000).toISOString()}`)]);
    for (const r of list) {
      const c = cards[r.id]; if (!c) continue;
      const el = c.el; c.epoch = r.lease.epoch;
      el.querySelector('.state').innerHTML = `State <strong class="${r.state === 'faulted' ? 'bad' : ''}">${esc(r.state)}</strong>${r.fault ? ` — fault: <span class="bad">${esc(r.fault.cause)}</span>${r.fault.detail ? ' (' + esc(r.fault.detail) + ')' : ''}` : ''}
        · payload ${fmt(r.mounted_payload.mass_kg, 2)} kg${r.current_job ? ` · running <a href="/experiments/${r.current_job}">#${r.current_job}</a>` : ''} · <abbr title="overruns: ticks that started later than their 2 ms slot; the safety checks run on every tick all the same (see Help)">${r.overruns} late tick${r.overruns === 1 ? '' : 's'}</abbr>`;
      const l = r.lease;
      el.querySelector('.lease').textContent = l.state === 'walk-up' ? 'Walk-up (no slot now)' : `${l.state}: ${l.holder || '?'} until ${clock(l.ends_at)} (${countdown(l.ends_at)} left)`;
      el.querySelector('.queue').textContent = r.queue.length === 0 ? 'Queue empty' : 'Queue: ' + r.queue.map((q) => `#${q.position + 1} ${q.experiment ? 'exp ' + q.experiment : ''}${q.eta_s != null ? ' (~' + Math.round(q.eta_s) + ' s)' : ''}`).join(', ');
      const mine = books.items.filter((b) => b.rig === r.id && b.status !== 'cancelled' && b.status !== 'ended');
      el.querySelector('.bookings').innerHTML = mine.length === 0 ? '<li class="muted">none</li>' : mine.map((b) => `<li>${clock(b.start)}–${clock(b.end)} ${esc(b.kind)} ${esc(b.user || '')} <button data-cancel="${b.id}" aria-label="Cancel booking ${b.id}">Cancel</button></li>`).join('');
    }
  };
  const safe = () => draw().catch((e) => ctx.banner(e.message, true));
  await safe();
  const timer = setInterval(safe, 2000);
  root.querySelector('#mon').addEventListener('click', async (e) => {
    const b = e.target.closest('button'); if (!b) return;
    const el = b.closest('section[data-rig]'); const rig = el.dataset.rig; const err = el.querySelector('.err');
    const act = b.dataset.act;
    try {
      err.textContent = ''; el.querySelector('.done').textContent = '';
      let done;
      if (act === 'estop') { await post(`/api/v1/rigs/${rig}/estop`); done = 'E-stop sent.'; }
      else if (act === 'clear') { await post(`/api/v1/rigs/${rig}/clear-fault`, undefined, { 'lease-epoch': String(cards[rig].epoch) }); done = 'Fault cleared.'; }
      else if (b.dataset.cancel) {
        // A booking is someone's slot: asked once.
        if (!window.confirm(`Cancel booking ${b.dataset.cancel}? Its holder loses the slot.`)) return;
        await api('DELETE', `/api/v1/bookings/${b.dataset.cancel}`); done = `Booking ${b.dataset.cancel} cancelled.`;
      } else return;
      el.querySelector('.done').textContent = done;
      await safe();
    } catch (x) { err.textContent = x.message; }
  });
  root.querySelector('#mon').addEventListener('submit', async (e) => {
    e.preventDefault();
    const f = e.target; const el = f.closest('section[data-rig]'); const rig = el.dataset.rig; const err = el.querySelector('.err');
    try {
      err.textContent = '';
      if (f.classList.contains('payload')) await api('PUT', `/api/v1/rigs/${rig}/payload`, { mass_kg: Number(f.kg.value), inertia_kgm2: 0 }, { 'lease-epoch': String(cards[rig].epoch) });
      else {
        const start = new Date(); const end = new Date(start.getTime() + Number(f.min.value) * 60000);
        await post('/api/v1/bookings', { rig, start: start.toISOString(), end: end.toISOString(), kind: 'maintenance', note: 'blocked from the monitor' });
      }
      await safe();
    } catch (x) { err.textContent = say(x); }
  });
  return () => { cancelAnimationFrame(raf); clearInterval(timer); for (const c of Object.values(cards)) { c.sock.close(); dispose(c.chart); } };
}
