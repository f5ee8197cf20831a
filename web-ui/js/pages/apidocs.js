// The HTTP API for people: the OpenAPI document the gateway generates from its routes
// (`/api/v1/openapi.json`), grouped by tag, each operation with its parameters (and their
// ranges), its body, its answers, and the scope it needs. Machines read the JSON itself.
import { get, esc } from '../api.js';

const ref = (doc, r) => r && r.$ref ? doc.components.schemas[r.$ref.split('/').pop()] || {} : (r || {});
const refName = (r) => (r && r.$ref ? r.$ref.split('/').pop() : null);

function type(doc, s) {
  if (!s) return '';
  if (s.$ref) return `<a href="#schema-${esc(refName(s))}">${esc(refName(s))}</a>`;
  if (s.oneOf || s.anyOf) return (s.oneOf || s.anyOf).map((x) => type(doc, x)).join(' | ');
  if (s.allOf) return s.allOf.map((x) => type(doc, x)).join(' & ');
  if (s.type === 'array') return `[${type(doc, s.items)}]`;
  let t = Array.isArray(s.type) ? s.type.join(' | ') : (s.type || 'object');
  if (s.enum) t = s.enum.map((v) => `"${esc(v)}"`).join(' | ');
  const range = [];
  if (s.minimum !== undefined) range.push(`≥ ${s.minimum}`);
  if (s.maximum !== undefined) range.push(`≤ ${s.maximum}`);
  if (s.minLength !== undefined) range.push(`length ≥ ${s.minLength}`);
  if (s.maxLength !== undefined) range.push(`length ≤ ${s.maxLength}`);
  return esc(t) + (range.length ? ` <span class="muted">(${esc(range.join(', '))})</span>` : '');
}

function schemaTable(doc, name, s) {
  const props = Object.entries(s.properties || {});
  const req = new Set(s.required || []);
  const rows = props.map(([k, v]) => `<tr><td><code>${esc(k)}</code>${req.has(k) ? '' : ' <span class="muted small">optional</span>'}</td><td>${type(doc, v)}</td><td class="small">${esc(v.description || '')}</td></tr>`).join('');
  const alt = (s.oneOf || s.enum) && !props.length ? `<p class="small">${type(doc, s)}</p>` : '';
  return `<details id="schema-${esc(name)}"><summary><code>${esc(name)}</code> ${esc((s.description || '').split('\n')[0])}</summary>${alt}
    ${rows ? `<table class="list"><thead><tr><th scope="col">Field</th><th scope="col">Type</th><th scope="col">Meaning</th></tr></thead><tbody>${rows}</tbody></table>` : ''}</details>`;
}

export async function render(root) {
  const doc = await get('/api/v1/openapi.json');
  const byTag = new Map((doc.tags || []).map((t) => [t.name, { t, ops: [] }]));
  for (const [path, item] of Object.entries(doc.paths)) {
    for (const [method, op] of Object.entries(item)) {
      const tag = (op.tags && op.tags[0]) || 'other';
      if (!byTag.has(tag)) byTag.set(tag, { t: { name: tag }, ops: [] });
      byTag.get(tag).ops.push({ method: method.toUpperCase(), path, op });
    }
  }
  const opHtml = ({ method, path, op }) => {
    const params = (op.parameters || []).map((p) => `<tr><td><code>${esc(p.name)}</code> <span class="muted small">${esc(p.in)}${p.required ? ', required' : ''}</span></td><td>${type(doc, p.schema)}</td><td class="small">${esc(p.description || '')}</td></tr>`).join('');
    const body = op.requestBody && Object.values(op.requestBody.content || {})[0];
    const answers = Object.entries(op.responses || {}).map(([code, r]) => {
      const c = r.content && Object.values(r.content)[0];
      return `<li><strong>${esc(code)}</strong> ${esc(r.description || '')}${c && c.schema ? ' — ' + type(doc, c.schema) : ''}</li>`;
    }).join('');
    return `<section class="card op"><h3><span class="badge">${esc(method)}</span> <code>${esc(path)}</code></h3>
      <p>${esc(op.summary || '')}${op.description ? '<br><span class="small">' + esc(op.description) + '</span>' : ''}</p>
      ${params ? `<table class="list"><caption class="small muted">Parameters</caption><thead><tr><th scope="col">Name</th><th scope="col">Type</th><th scope="col">Meaning</th></tr></thead><tbody>${params}</tbody></table>` : ''}
      ${body ? `<p class="small">Body (JSON): ${type(doc, body.schema)}</p>` : ''}
      <ul class="small">${answers}</ul></section>`;
  };
  root.innerHTML = `<h1>HTTP API</h1>
    <p>${esc(doc.info.title)} ${esc(doc.info.version)}. Every route, generated from the gateway's code; the same as
    <a href="/api/v1/openapi.json">/api/v1/openapi.json</a> (OpenAPI ${esc(doc.openapi)}), which scripts and code generators read.
    Send <code>Authorization: Bearer TOKEN</code> (<code>rig-gateway token create</code>) or use this browser's session.
    Every error is <code>application/problem+json</code> naming the field and the allowed range.</p>
    <nav aria-label="Sections" class="row">${[...byTag.values()].map(({ t }) => `<a href="#tag-${esc(t.name)}">${esc(t.name)}</a>`).join(' ')} <a href="#schemas">schemas</a></nav>
    ${[...byTag.values()].filter((g) => g.ops.length).map(({ t, ops }) => `<h2 id="tag-${esc(t.name)}">${esc(t.name)}</h2><p class="muted">${esc(t.description || '')}</p>${ops.map(opHtml).join('')}`).join('')}
    <h2 id="schemas">Schemas</h2>${Object.entries(doc.components.schemas || {}).map(([n, s]) => schemaTable(doc, n, ref(doc, s))).join('')}`;
}
