// The rigs: state, mounted payload, the lease (holder, countdown with the 5- and 1-minute
// warnings in your slot), the realtime queue with positions and ETAs, your next booking.
import { get, post, esc, fmt, countdown, when, clock } from '../api.js';

function leaseText(l, me) {
  if (l.state === 'walk-up') return `<span class="ok">walk-up</span>: realtime runs queue first come, first served`;
  const who = l.yours ? 'your slot' : (l.state === 'maintenance' ? 'maintenance' : `booked${l.holder ? ' by ' + esc(l.holder) : ''}`);
  return `<strong>${who}</strong> until ${clock(l.ends_at)} (<span data-countdown="${esc(l.ends_at)}">${countdown(l.ends_at)}</span> left)`;
}

export async function render(root, _, ctx) {
  root.innerHTML = `<h1>Rigs</h1><div class="grid" id="rigs"></div><h2>Your next bookings</h2><div id="mine" class="card muted">…</div>`;
  let timer, lastOk = null;
  const draw = async () => {
    let rigs, mine;
    try {
      [rigs, mine] = await Promise.all([get('/api/v1/rigs'), get('/api/v1/bookings?mine=true')]);
    } catch (e) {
      // Never pass the last answer off as current: grey it and say since when.
      root.querySelector('#rigs').classList.add('stale');
      ctx.banner(`Not live: ${e.message}. Shown: the state at ${lastOk ? clock(lastOk.toISOString()) : '–'}; retrying.`, true);
      return;
    }
    lastOk = new Date();
    ctx.banner('');
    const el = root.querySelector('#rigs');
    el.classList.remove('stale');
    el.innerHTML = rigs.map((r) => `
      <section class="card" aria-labelledby="rig-${esc(r.id)}">
        <h2 id="rig-${esc(r.id)}">${esc(r.id)} <span class="badge">${esc(r.backend)}</span></h2>
        <p>State: <strong class="${r.state === 'faulted' ? 'bad' : ''}">${esc(r.state)}</strong>${r.fault ? ` (${esc(r.fault.cause)})` : ''}</p>
        <p>Payload: ${fmt(r.mounted_payload.mass_kg, 2)} kg</p>${r.link ? linkText(r.link) : ''}
        <p>${leaseText(r.lease, ctx.me)}</p>
        <p>Queue: ${r.queue.length === 0 ? 'empty' : r.queue.map((q) => `#${q.position + 1}${q.yours ? ` <strong>yours${q.experiment ? ' (' + q.experiment + ')' : ''}</strong>` : ''}${q.eta_s != null ? ', ends in ~' + Math.round(q.eta_s) + ' s' : ''}`).join('; ')}</p>
        <div class="row"><a class="button primary" href="/live/${esc(r.id)}">Live view</a>
          <button class="estop" data-rig="${esc(r.id)}" aria-label="Emergency stop ${esc(r.id)}">STOP</button></div>
      </section>`).join('');
    for (const b of el.querySelectorAll('button.estop')) b.onclick = () => post(`/api/v1/rigs/${b.dataset.rig}/estop`).then(draw);
    const up = mine.items.filter((b) => b.status !== 'ended');
    root.querySelector('#mine').innerHTML = up.length === 0 ? 'None. <a href="/bookings">Book a slot</a>.' :
      '<ul>' + up.map((b) => `<li>${esc(b.rig)}: ${when(b.start)} – ${clock(b.end)} (${esc(b.status)})</li>`).join('') + '</ul>';
    warn(rigs, ctx);
  };
  await draw();
  timer = setInterval(draw, 2000);
  const tick = setInterval(() => { for (const s of root.querySelectorAll('[data-countdown]')) s.textContent = countdown(s.dataset.countdown); }, 1000);
  return () => { clearInterval(timer); clearInterval(tick); };
}

/// A real rig's I/O node: where, whether it answers, what the gateway's checks counted.
function linkText(l) {
  const state = l.online ? '<span class="ok">online</span>' : '<strong class="bad">not answering</strong>';
  const counted = ['lost', 'late', 'duplicated', 'reordered', 'corrupted'].filter((k) => l[k] > 0).map((k) => `${l[k]} ${k}`);
  const lat = l.latency_p99_us != null ? `, response p99 ${l.latency_p99_us} µs` : '';
  return `<p>I/O node ${esc(l.node)} (${esc(l.transport)}): ${state}; ${l.frames} frames${counted.length ? ' (' + counted.join(', ') + ')' : ''}${lat}</p>`;
}

/// The 5- and 1-minute warnings of the caller's own slot.
export function warn(rigs, ctx) {
  // The warning goes once the slot has ended (the banner is cleared only if it is ours).
  const mine = rigs.some((r) => r.lease.state === 'booked' && r.lease.yours);
  const b = document.getElementById('banner');
  if (!mine && b.dataset.slotWarning) { ctx.banner(''); delete b.dataset.slotWarning; }
  for (const r of rigs) {
    const l = r.lease;
    if (l.state !== 'booked' || !l.yours) continue;
    const left = (Date.parse(l.ends_at) - Date.now()) / 1000;
    if (left <= 60) ctx.banner(`Your slot on ${r.id} ends in under a minute: a running experiment will be stopped.`, true);
    else if (left <= 300) ctx.banner(`Your slot on ${r.id} ends in under 5 minutes.`);
    else continue;
    b.dataset.slotWarning = '1';
  }
}
