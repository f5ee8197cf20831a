// Plots: uPlot charts fed from ring buffers and redrawn once per animation frame (never
// once per message), so a 500 Hz stream scrolls at the display's rate.

export const SIGNALS = ['theta_t_ref', 'theta_m_ref', 'theta_m', 'theta_t', 'theta_t_est', 'gamma_c', 'voltage'];
export const COLORS = { theta_t_ref: '#888888', theta_m_ref: '#b07aa1', theta_m: '#4e79a7', theta_t: '#e15759',
  theta_t_est: '#f28e2b', gamma_c: '#59a14f', voltage: '#76b7b2' };
export const LABELS = { theta_t_ref: 'θt ref', theta_m_ref: 'θm ref', theta_m: 'θm', theta_t: 'θt', theta_t_est: 'θt est',
  gamma_c: 'Γc (N m)', voltage: 'V (V)' };

/// A fixed-size ring of columns (time plus signals).
export class Ring {
  constructor(cols, cap) { this.cap = cap; this.n = 0; this.head = 0; this.cols = cols.map(() => new Float64Array(cap)); this.names = cols; }
  push(row) { for (let i = 0; i < row.length; i++) this.cols[i][this.head] = row[i]; this.head = (this.head + 1) % this.cap; if (this.n < this.cap) this.n++; }
  clear() { this.n = 0; this.head = 0; }
  // Columns in time order (copies; uPlot keeps references), NaN as null.
  ordered() {
    const start = (this.head - this.n + this.cap) % this.cap;
    return this.cols.map((c) => {
      const out = new Float64Array(this.n);
      if (start + this.n <= this.cap) out.set(c.subarray(start, start + this.n));
      else { const k = this.cap - start; out.set(c.subarray(start)); out.set(c.subarray(0, this.n - k), k); }
      return gaps(out);
    });
  }
}

/// uPlot draws `null` as a gap but a NaN spoils a whole axis's range: a column with a
/// missing value (no reference when idle, no ground truth on a real rig) becomes an array
/// with nulls; a whole one stays a typed array.
export function gaps(a) {
  for (let i = 0; i < a.length; i++) {
    if (Number.isNaN(a[i])) return Array.from(a, (v) => (Number.isNaN(v) ? null : v));
  }
  return a;
}

/// A chart in the page's colours. A series with `scale: 'NAME'` gets its own axis on the right.
export function chart(el, title, series, opts = {}) {
  const width = Math.max(240, el.clientWidth || 600);
  const fg = getComputedStyle(document.documentElement).getPropertyValue('--fg').trim() || '#1b1d21';
  const grid = { stroke: 'rgba(128,128,128,.2)' };
  // A flat signal (an idle arm) gets a unit-wide range, not uPlot's default 0..100.
  const range = (u, min, max) => (min === max ? [min - 1, max + 1] : uPlot.rangeNum(min, max, 0.1, true));
  const extra = [...new Set(series.map((s) => s.scale).filter(Boolean))];
  // Every value axis names its unit: given, or the title's "(unit)".
  const ylabel = opts.ylabel ?? ((title.match(/\(([^)]+)\)/) || [])[1] || '');
  // Tick labels with the digits a narrow range needs (0.495, 0.5, 0.505, not 0.5 three times).
  const ticks = (u, splits) => splits.map((v) => (v == null ? '' : String(+v.toPrecision(4))));
  const o = {
    title, width, height: opts.height || 200,
    scales: { x: { time: false, ...(opts.xlog ? { distr: 3, log: 10 } : {}), ...(opts.span ? { range: spanRange(opts.span, opts.spanEnd) } : {}) }, y: { range },
              ...Object.fromEntries(extra.map((k) => [k, { range }])) },
    // A compact time axis and ticks every 18 px at least, so that a short plot (150 px)
    // still shows three or more labelled magnitudes, never a lone "0".
    axes: [{ label: opts.xlabel || 't (s)', stroke: fg, grid, size: 32, labelSize: 18, labelGap: 0 },
           { label: ylabel, stroke: fg, grid, values: ticks, size: 60, space: 18 },
           ...extra.map((k) => ({ scale: k, side: 1, label: k, stroke: fg, grid: { show: false }, values: ticks, size: 60, space: 18 }))],
    series: [{ label: opts.xlabel || 't' }, ...series.map((s) => ({ label: s.label, stroke: s.color, width: 1.5,
      ...(s.dash ? { dash: s.dash } : {}), ...(s.scale ? { scale: s.scale } : {}) }))],
    cursor: { drag: { x: true, y: false }, ...(opts.sync ? { sync: opts.sync } : {}) },
    legend: { live: true },
  };
  const u = new uPlot(o, [[], ...series.map(() => [])], el);
  const ro = new ResizeObserver(() => u.setSize({ width: Math.max(240, el.clientWidth), height: o.height }));
  ro.observe(el);
  u._ro = ro;
  return u;
}

/// A live plot's time axis always spans `span` seconds, so "the last 10 s" looks like 10 s
/// from the first sample on: [first, first + span] until it is full, then it scrolls. With
/// `end`, the newest sample sits at the right edge ([newest - span, newest]).
function spanRange(span, end) {
  return (u, min, max) => {
    if (min == null || max == null) return end ? [-span, 0] : [0, span];
    return end ? [max - span, max] : [Math.max(min, max - span), Math.max(max, min + span)];
  };
}

export function dispose(u) { if (u) { if (u._ro) u._ro.disconnect(); u.destroy(); } }
