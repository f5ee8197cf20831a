// Help: one page of short sections, one per dashboard page (each page's "Help" link in the
// header opens its section), and the background a student needs who has not read the paper:
// the arm, the two loops of the controller, and what each plot shows.

const SECTIONS = [
  ['start', 'The arm and its experiment', `
    <p>The rig is a <strong>single-link flexible arm</strong>: a motor turns a hub (angle <strong>θm</strong>) and a long thin
    link bends as it moves, so the tip (angle <strong>θt</strong>) lags, overshoots and vibrates. A strain gauge at the
    root of the link measures the <strong>coupling torque Γc</strong> with which the bending link pulls on the hub; the
    motor is driven by a <strong>voltage V</strong> (±10 V). A payload of 0 to 0.3 kg at the tip slows the vibration
    down (its first mode is about 1 Hz unloaded, 0.5 Hz at 0.3 kg).</p>
    <p>The experiment of the paper (Pereira, Aphale, Feliu and Moheimani) moves the tip by 0.5 rad in 1 s along a
    smooth (Bezier) path, records 5 s and asks: how fast does the tip settle, how much does it overshoot, and how
    much vibration is left?</p>
    <h3>The controller: two loops</h3>
    <p>The <strong>inner loop</strong> is a PD controller on the hub angle (gains Kp, Kv derived from the time constant
    α). It also adds Γc back to the voltage (the <em>decoupling</em>), so the hub moves as if the link were not
    there. On its own (controller “PD only”) the hub follows the path well but the link keeps ringing.</p>
    <p>The <strong>outer loop</strong> is <strong>Integral Resonant Control (IRC)</strong>: it feeds the measured coupling torque
    Γc back into the hub's reference through an integrator with gain <strong>Kc</strong> and a feed-through
    <strong>Df</strong>. The hub then moves slightly against each swing of the link, which damps the vibration. The
    reference is shaped with α̂ and filtered with β. Eq. (23) of the paper is the condition on these gains for
    the loop to be stable; the New experiment page checks it as you type.</p>`],
  ['rigs', 'Rigs', `
    <p>Each card is one rig: its state (idle, arming, running, settling, stopping, faulted), the payload mounted on
    it, who may run on it now (walk-up, or a booked slot with its countdown) and the queue of realtime runs with
    their expected end. <strong>STOP</strong> is the emergency stop: it brings the arm to rest safely and marks the rig
    faulted until an instructor clears it. “Live view” shows the rig's signals as they happen.</p>`],
  ['new', 'New experiment', `
    <p>Pick the rig, the <strong>pacing</strong> (batch: a simulation as fast as the computer allows, done in a moment;
    realtime: on the rig's own 500 Hz loop, in your slot or walk-up, watchable live), the controller, the payload,
    the gains and the path of the tip. The plot previews the path: the angle and its speed on the left axis (rad,
    rad/s), its acceleration on the right axis (rad/s²).</p>
    <p>“Before you run it” updates as you type: whether Eq. (23) holds and which α it allows with your other gains,
    whether the closed loop is stable for every payload, and how many decibels each vibration mode is expected to
    be damped. A value out of range is refused next to its field, with the range allowed.</p>`],
  ['results', 'Results', `
    <p>Your experiments (instructors: everyone's), newest first, with the key figures: settling time (the time
    after which the tip stays within 2 % of the target), overshoot, and residual vibration (the RMS of the tip's
    motion after the move). Tick two or more to compare them.</p>`],
  ['detail', 'One experiment', `
    <p>While it runs: its progress and time left. When it ends: its metrics, the parameters it ran with, and every
    signal. <em>Angles</em>: the tip's reference θt ref, the hub's reference θm ref (the IRC's output), the hub θm, the
    tip θt (on the simulated arm; a real rig has no tip sensor) and the tip as the observer estimates it. <em>Coupling
    torque</em>: how hard the link pulls on the hub, the signal IRC feeds back. <em>Motor voltage</em>: what the
    controller asked of the motor (±10 V is the limit). <em>Tip error</em>: reference minus tip.</p>
    <p>Drag across a plot to zoom in, double-click to zoom out; the plots share one cursor, and hovering shows the
    values. Downloads: CSV (a spreadsheet), JSON, and MCAP (for Foxglove Studio or PlotJuggler).</p>`],
  ['compare', 'Compare', `
    <p>Several experiments on the same axes (as the paper's Figs. 7 to 9 compare PD alone with IRC), with their
    metrics side by side.</p>`],
  ['frf', 'Frequency response', `
    <p>The Bode magnitude, in dB over frequency in Hz. The grey dashed curve is the <strong>open loop</strong>
    Gm·G2: its input is the hub's reference θm ref, its output the coupling torque Γc (the model the paper
    identifies in Fig. 5). The red curve is the <strong>closed loop</strong> with your gains: input the tip's
    reference θt ref, output Γc (Fig. 6). Each peak is a vibration mode; the lower the red peak below the grey one,
    the more that mode is damped.</p>
    <p><strong>Tune</strong> searches Kc and Df. It scores every pair by the damping of the first modes over the payload
    range (under Eq. (23)), simulates the best few by damping and the best few by decay rate, and proposes the one
    with the shortest worst-case settling time and least residual vibration. The proposal's damping ratio ζ can be
    lower than your gains' while it settles sooner: what makes a vibration die out fast is its decay rate
    (ζ times its frequency), and a mode with a little less damping but a higher frequency, or gains that move the
    slow first mode, can decay sooner. The map shows ζ over Kc × Df (darker: more damping; blank: Eq. (23) does
    not hold); the big ring is the proposal, the small one your gains.</p>
    <p><strong>Identify this arm</strong> measures the arm instead of trusting the model: the gateway designs an
    experiment for the payload (a sum of sines repeated period after period, dense around the modes it expects),
    runs it, and fits the modes to what was measured. Each mode comes with a 95 % interval, from how much the
    periods differ from one another; the model is called reliable only when every interval is narrow (1 % in
    frequency, 25 % in damping) and nothing else is wrong (too few periods, saturation, a mode missing). Quick,
    standard and thorough trade minutes for narrower intervals. A model fitted to the paper's noise input is
    marked unreliable when its windowed segments cannot resolve peaks this sharp (with the paper's record,
    always). A tune refuses an unreliable
    model unless asked.</p>`],
  ['bookings', 'Bookings', `
    <p>A week's calendar of each rig: your slots in green, others' in blue, maintenance in grey. In your slot only
    you can run realtime experiments on the rig; you are warned 5 minutes and 1 minute before it ends, and may
    extend it if the next slot is free. Times are in your computer's time zone.</p>`],
  ['live', 'Live view', `
    <p>The rig's signals as they happen: the last 10 s at every sample (500 per second), or the last 60 s as the
    minimum and maximum of every 20 ms (so no peak is lost). Time is in seconds since the experiment on the rig
    started. The drawing shows the hub and the link's bending, ten times exaggerated so that millimetres can be
    seen. After a run, a simulated arm is reset to rest (0 rad) for the next one, so the drawing jumps back.</p>
    <p>If the connection drops, the page says “not live” and greys the plots until it is back. <strong>E-STOP</strong>
    (or the Esc key) stops the arm.</p>
    <p><strong>Camera</strong>: the rig's video beside the plots (a simulated rig's is drawn from its own samples).
    Lower its size and rate under “Video” on a slow connection, or turn it off. During someone else's slot, or while
    another user's experiment runs, it shows a card saying so instead. If the camera is lost the page says since
    when; the gateway keeps trying, and the plots and the arm are not affected. Each realtime run keeps its video:
    its result page plays it with the plots' cursor in step. The strip of black and white cells along the bottom of
    a frame is the frame's number and time, for tools that measure the video's delay.</p>
    <p>For instructors, the loop's counters: <strong>ticks</strong> are the control loop's 2 ms steps;
    <strong>late ticks (overruns)</strong> are steps that started after their slot because the computer was busy. A
    few on a shared machine are harmless; the safety checks run on every tick all the same.</p>`],
  ['monitor', 'Monitor (instructors)', `
    <p>Every rig at a glance: state, fault and its cause, who holds it, the queue, a mini-plot of the tip and hub
    over the last 10 s (the minimum and maximum of each 20 ms, time in seconds before now), and today's bookings.
    From here: STOP, clear a fault, set the mounted payload, block the rig for maintenance, cancel a booking.</p>`],
  ['class', 'Class runs (instructors)', `
    <p>Every student's experiments in a date range, grouped by student, by day or by booked slot, with the metrics
    side by side; filter by student, rig and status, and download the table as CSV for grading.</p>`],
  ['courses', 'Courses and assignments', `
    <p>Your courses: those your LMS opened the lab from, and those an instructor put you in. A course may limit
    which rigs you book and how long and how often. An assignment names the experiment to run (some fields fixed)
    and the criteria on the run's metrics that earn points; choose your gains and run it. Each run is scored when it
    ends, and your best score goes to the LMS gradebook when the course came from one. Instructors see the class's
    best scores, the members, bring the roster from the LMS, and place new assignments.</p>`],
  ['users', 'Users', `
    <p>The class list. Admins add accounts (one at a time or a roster), reset a password (a one-time link), disable,
    enable and remove them; instructors see the list.</p>`],
  ['account', 'Your account', `<p>Change your password. A reset or roster link asks for a new one first.</p>`],
  ['apidocs', 'HTTP API', `
    <p>Everything the dashboard does is an HTTP call that a script can make too (CI pipelines do). This page lists
    every operation with its parameters and answers, from the gateway's OpenAPI document.</p>`],
  ['login', 'Signing in', `<p>With your university's single sign-on when the lab has one, from your LMS course, or with the name and password your instructor gave you, or the one-time link they sent.</p>`],
];

export async function render(root) {
  root.innerHTML = `<h1>Help</h1>
    <nav aria-label="Help sections" class="toc"><ul>${SECTIONS.map(([id, title]) => `<li><a href="#${id}">${title}</a></li>`).join('')}</ul></nav>
    ${SECTIONS.map(([id, title, body]) => `<section class="card help-section" id="${id}" aria-labelledby="h-${id}" tabindex="-1"><h2 id="h-${id}">${title}</h2>${body}</section>`).join('')}`;
  const go = () => {
    const el = location.hash && root.querySelector(location.hash);
    if (el) { el.scrollIntoView(); el.focus({ preventScroll: true }); }
  };
  go();
  window.addEventListener('hashchange', go);
  return () => window.removeEventListener('hashchange', go);
}
