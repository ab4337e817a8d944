/* btfd console — the operator's page. Plain JavaScript, no library, no build
 * step. It uses only btfd's public REST API (docs/operator.md):
 *   - a poll every POLL_MS of /health, /api/v1/rig and /api/v1/queue, which
 *     is also how it notices btfd going away and coming back;
 *   - the running scan's event stream, read with fetch() (EventSource cannot
 *     send the Authorization header), reconnected while the scan is live;
 *   - pictures fetched with the token and shown as blob: URLs (the page's
 *     Content-Security-Policy allows images from btfd and blob: only).
 * A 401 anywhere opens the token prompt; the token is kept for the tab's
 * session (sessionStorage) and sent as a Bearer header. */
'use strict';

const POLL_MS = 1500;
const $ = (id) => document.getElementById(id);

/* ---- the API ---------------------------------------------------------------- */

let token = sessionStorage.getItem('btfd-token') || '';
let tokenPrompt = null; // the pending prompt's promise, shared by every 401

function askToken(message) {
  if (!tokenPrompt) {
    tokenPrompt = new Promise((resolve) => {
      const dlg = $('token-dialog');
      $('token-err').textContent = message || (token ? 'That token was refused.' : '');
      $('token-input').value = '';
      const submit = (ev) => {
        ev.preventDefault();
        token = $('token-input').value.trim();
        sessionStorage.setItem('btfd-token', token);
        dlg.close();
      };
      $('token-form').addEventListener('submit', submit);
      /* submitted, or dismissed with Escape: the call that asked tries again
       * (and asks again while btfd refuses it) */
      dlg.addEventListener('close', () => {
        $('token-form').removeEventListener('submit', submit);
        tokenPrompt = null;
        resolve();
      }, { once: true });
      dlg.showModal();
      $('token-input').focus();
    });
  }
  return tokenPrompt;
}

function authHeaders(extra) {
  const h = Object.assign({}, extra || {});
  if (token) h.Authorization = 'Bearer ' + token;
  return h;
}

async function api(path, opts) {
  opts = opts || {};
  const headers = authHeaders(opts.headers);
  let body;
  if (opts.json !== undefined) {
    headers['Content-Type'] = 'application/json';
    body = JSON.stringify(opts.json);
  }
  const r = await fetch(path, { method: opts.method || 'GET', headers, body, cache: 'no-store' });
  if (r.status === 401) {
    await askToken();
    return api(path, opts);
  }
  return r;
}

class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

async function apiJson(path, opts) {
  const r = await api(path, opts);
  let j = null;
  try {
    j = await r.json();
  } catch (e) {
    j = null;
  }
  if (!r.ok) {
    const e = j && j.error ? j.error : {};
    throw new ApiError(r.status, e.code || 'http_' + r.status, e.message || 'HTTP ' + r.status);
  }
  return j;
}

/* A picture fetched with the token into an <img> (a blob: URL). */
async function showImage(img, path) {
  const r = await api(path);
  if (!r.ok) throw new ApiError(r.status, 'image', 'HTTP ' + r.status);
  const blob = await r.blob();
  const old = img.dataset.url;
  img.dataset.url = URL.createObjectURL(blob);
  img.src = img.dataset.url;
  if (old) URL.revokeObjectURL(old);
  return r;
}

function clearImage(img) {
  const old = img.dataset.url;
  delete img.dataset.url;
  delete img.dataset.scan;
  delete img.dataset.etag;
  img.removeAttribute('src');
  if (old) URL.revokeObjectURL(old);
}

/* ---- small helpers ------------------------------------------------------------ */

function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === 'class') e.className = v;
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k instanceof Node ? k : document.createTextNode(String(k)));
  return e;
}

function svg(tag, attrs) {
  const e = document.createElementNS('http://www.w3.org/2000/svg', tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  return e;
}

function clock(s) {
  if (s === null || s === undefined || !isFinite(s) || s < 0) return '--:--';
  s = Math.round(s);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
  const mm = String(m).padStart(h ? 2 : 1, '0'), ss = String(r).padStart(2, '0');
  return h ? `${h}:${mm}:${ss}` : `${mm}:${ss}`;
}

function num(v, digits) {
  return v === null || v === undefined || !isFinite(v) ? '—' : Number(v).toPrecision(digits || 3);
}

function confirmAction(text) {
  return new Promise((resolve) => {
    const dlg = $('confirm-dialog');
    $('confirm-text').textContent = text;
    dlg.returnValue = '';
    dlg.addEventListener('close', () => resolve(dlg.returnValue === 'yes'), { once: true });
    dlg.showModal();
    $('confirm-no').focus();
  });
}

/* ---- rig, health, queue: the poll ------------------------------------------------ */

let connected = null;
let runningId = null;
let queueOrder = [];

function setConn(ok, text) {
  const c = $('conn');
  c.textContent = text;
  c.className = 'pill ' + (ok ? 'good' : 'bad');
  connected = ok;
}

function renderRig(rig) {
  const dl = $('rig-list');
  dl.replaceChildren();
  const row = (k, v) => dl.append(el('dt', {}, k), el('dd', {}, v));
  row('preset', rig.preset);
  const h = rig.health;
  if (!h) {
    row('devices', rig.open_error ? 'not open: ' + rig.open_error : 'not open (no scan yet)');
  } else {
    row('backends', `light ${h.light}, camera ${h.camera}, stage ${h.stage}, trigger ${h.trigger || 'none'}` +
        (h.simulated ? ' (simulated)' : ''));
    const ls = h.light_status;
    row('dome', `${ls.ready ? 'ready' : 'not ready'}, ${num(ls.temperature_c)} °C` +
        (ls.over_temp ? ', OVER TEMPERATURE' : '') + (ls.over_current ? ', OVER CURRENT' : '') +
        (ls.interlock_open ? ', interlock open' : ''));
    row('interlock', h.interlock_open ? 'OPEN' : 'closed');
    row('turntable', `${num(h.stage_deg, 4)}°`);
    const cc = h.camera_counters;
    row('cameras', `${cc.frames} frames, ${cc.missing_packets} missing packets, ${cc.timeouts} timeouts, ` +
        `${cc.underruns} underruns, ${cc.reconnects} reconnects`);
    for (const c of h.cameras || [])
      row(`camera ${c.camera}`, `${c.frames} frames, ${c.missing_packets} missing packets, ` +
          `${c.timeouts} timeouts, ${c.reconnects} reconnects`);
    if (h.last_error) row('last error', h.last_error);
    row('live', rig.health_live ? 'yes (a scan holds the rig)' : 'last seen');
  }
  const a = $('alarm');
  const alarms = rig.alarms || [];
  a.hidden = alarms.length === 0;
  a.textContent = alarms.join(' · ');
}

async function poll() {
  try {
    const r = await fetch('/health', { cache: 'no-store' });
    const h = await r.json();
    $('version').textContent = 'v' + h.version;
    $('health').textContent = h.status;
    $('health').className = 'pill ' + (h.status === 'ok' ? 'good' : 'bad');
    if (connected !== true) {
      setConn(true, 'connected');
      refreshLists();
    }
  } catch (e) {
    setConn(false, 'btfd unreachable: retrying');
    return;
  }
  try {
    renderRig(await apiJson('/api/v1/rig'));
    const q = await apiJson('/api/v1/queue');
    queueOrder = q.order;
    if (q.running !== runningId) {
      runningId = q.running;
      if (runningId) follow(runningId);
    }
    await renderQueue(q.order);
  } catch (e) {
    if (!(e instanceof ApiError)) setConn(false, 'btfd unreachable: retrying');
  }
}

/* the queued scans' samples come from the history's queued page */
async function renderQueue(order) {
  const ol = $('queue-list');
  $('queue-empty').hidden = order.length > 0;
  let names = {};
  if (order.length) {
    const page = await apiJson('/api/v1/scans?state=queued&limit=1000');
    for (const s of page.scans) names[s.id] = s.sample;
  }
  const key = order.map((id) => id + names[id]).join(',');
  if (ol.dataset.key === key) return;
  ol.dataset.key = key;
  ol.replaceChildren();
  order.forEach((id, i) => {
    const up = el('button', { type: 'button', class: 'small', 'aria-label': `move ${id} up`,
      onclick: () => moveQueued(id, i - 1) }, '↑');
    const down = el('button', { type: 'button', class: 'small', 'aria-label': `move ${id} down`,
      onclick: () => moveQueued(id, i + 1) }, '↓');
    if (i === 0) up.disabled = true;
    if (i === order.length - 1) down.disabled = true;
    ol.append(el('li', { 'data-id': id }, `${id} ${names[id] || ''} `, up, ' ', down));
  });
  $('queue-clear').disabled = order.length === 0;
  $('queue-empty').hidden = order.length > 0;
}

async function moveQueued(id, position) {
  try {
    const r = await apiJson('/api/v1/queue/move', { method: 'POST', json: { id, position } });
    queueOrder = r.order;
    await renderQueue(r.order);
  } catch (e) {
    alertError('queue', e);
  }
}

function alertError(where, e) {
  $('err-form').textContent = `${where}: ${e.message}`;
}

/* ---- the running scan ---------------------------------------------------------- */

let stream = null; // { id, ctrl, final }
let plot = { id: null, pts: [] };
let shown = null;  // the status shown in the running panel

function showStatus(s) {
  shown = s;
  $('run-none').hidden = true;
  $('run-body').hidden = false;
  $('run-id').textContent = s.id;
  $('run-sample').textContent = s.sample;
  $('run-state').textContent = s.state;
  $('run-class').textContent = s.class ? `class ${s.class}` : '';
  $('run-progress').value = s.progress || 0;
  const ended = ['completed', 'stopped', 'aborted', 'failed'].includes(s.state);
  $('run-text').textContent = `step ${s.steps_done} of ${s.steps_total} · rig time ${clock(s.rig_elapsed_s)}` +
    (ended ? '' : ` · ETA ${clock(s.rig_remaining_s)}`) +
    (s.estimated_log_rmse !== undefined ? ` · estimated log-RMSE ${num(s.estimated_log_rmse)}` : '');
  $('run-message').textContent = s.message || '';
  const live = s.state === 'running' || s.state === 'paused';
  $('btn-pause').disabled = s.state !== 'running';
  $('btn-resume').disabled = s.state !== 'paused';
  $('btn-stop').disabled = !live;
  $('btn-abort').disabled = !live;
}

function addPoint(t, e) {
  if (e === null || e === undefined || !isFinite(e) || !isFinite(t)) return;
  const last = plot.pts[plot.pts.length - 1];
  if (last && last[0] === t && last[1] === e) return;
  plot.pts.push([t, e]);
  drawPlot();
}

function drawPlot() {
  const g = $('errplot');
  g.replaceChildren();
  const W = 360, H = 200, L = 40, R = 10, T = 10, B = 24;
  const pts = plot.pts;
  const tmax = Math.max(10, ...pts.map((p) => p[0])) * 1.05;
  const emax = Math.max(0.1, ...pts.map((p) => p[1])) * 1.1;
  const x = (t) => L + (t / tmax) * (W - L - R), y = (e) => H - B - (e / emax) * (H - T - B);
  g.append(svg('line', { class: 'axis', x1: L, y1: H - B, x2: W - R, y2: H - B }));
  g.append(svg('line', { class: 'axis', x1: L, y1: T, x2: L, y2: H - B }));
  for (let i = 0; i <= 4; i++) {
    const ty = svg('text', { x: 2, y: y((emax * i) / 4) + 3 });
    ty.textContent = ((emax * i) / 4).toPrecision(2);
    const tx = svg('text', { x: x((tmax * i) / 4) - 8, y: H - 8 });
    tx.textContent = Math.round((tmax * i) / 4);
    g.append(ty, tx);
  }
  if (pts.length > 1)
    g.append(svg('polyline', { class: 'line', points: pts.map((p) => `${x(p[0])},${y(p[1])}`).join(' ') }));
  for (const p of pts) g.append(svg('circle', { cx: x(p[0]), cy: y(p[1]), r: 2.5 }));
  g.dataset.points = String(pts.length);
}

function addWarning(text, cls) {
  const ul = $('warnings');
  for (const li of ul.children) if (li.textContent === text) return;
  ul.append(el('li', { class: cls || 'warn' }, text));
}

function onEvent(id, type, d) {
  if (!shown || shown.id !== id) shown = { id };
  if (type === 'status') {
    showStatus(d);
    addPoint(d.rig_elapsed_s, d.estimated_log_rmse);
  } else if (type === 'progress') {
    showStatus(Object.assign({}, shown, d, { progress: d.steps_total ? d.steps_done / d.steps_total : 0 }));
    addPoint(d.rig_elapsed_s, d.estimated_log_rmse);
    refreshPreview(id);
  } else if (type === 'quality') {
    for (const w of d.warnings || []) addWarning(w);
    addWarning(`verdict ${d.verdict}: estimated log-RMSE ${num(d.estimated_log_rmse)}, ` +
      `${d.saturated} saturated, ${d.clamped} clamped, ${d.unconverged_texels} unconverged texels`,
      d.verdict === 'ok' ? 'ok' : 'warn');
  } else if (type === 'class') {
    addWarning(`class ${d.chosen} chosen by the frames after ${d.steps} steps` +
      (d.switch ? ' (its schedule takes over)' : ''), 'ok');
  } else if (type === 'error') {
    addWarning(d.message || JSON.stringify(d));
  } else if (type === 'state') {
    showStatus(Object.assign({}, shown, d, d.state === 'completed' ? { progress: 1 } : {}));
    if (['completed', 'stopped', 'aborted', 'failed'].includes(d.state)) {
      if (stream && stream.id === id) stream.final = true;
      refreshPreview(id);
      refreshLists();
    }
  } else if (type === 'overrun') {
    apiJson(`/api/v1/scans/${id}`).then(showStatus).catch(() => {});
  }
}

let previewBusy = false;
/* The preview by a conditional GET: its ETag (btfd's) answers 304 while the
 * picture is the one shown, so once a scan has a picture a progress event
 * costs one small request. */
async function refreshPreview(id) {
  if (previewBusy) return;
  previewBusy = true;
  try {
    const img = $('preview');
    const same = img.dataset.scan === id && img.dataset.etag;
    /* until this scan's first picture, the status says whether there is
     * one (a GET of none would log a 409 in the browser each step) */
    if (!same && !(await apiJson(`/api/v1/scans/${id}`)).has_preview) {
      if (stream && stream.id === id) clearImage(img);
      return;
    }
    const r = await api(`/api/v1/scans/${id}/preview.png`,
      { headers: same ? { 'If-None-Match': img.dataset.etag } : {} });
    /* a picture of another scan must never stand for this one: a scan that
     * has none yet shows none, and a reply for a scan no longer followed is
     * dropped */
    if (!stream || stream.id !== id || r.status === 304) return;
    if (!r.ok) {
      if (r.status === 409 || r.status === 404) clearImage(img);
      return;
    }
    const blob = await r.blob();
    if (!stream || stream.id !== id) return;
    const old = img.dataset.url;
    img.dataset.url = URL.createObjectURL(blob);
    img.src = img.dataset.url;
    if (old) URL.revokeObjectURL(old);
    img.dataset.scan = id;
    img.dataset.etag = r.headers.get('ETag') || '';
  } catch (e) {
    /* the next event tries again */
  } finally {
    previewBusy = false;
  }
}

/* The scan's events so far (its log), so a page opened mid-scan, or after
 * a btfd restart, draws the whole curve. */
async function backfill(id) {
  try {
    const log = await apiJson(`/api/v1/scans/${id}/log`);
    for (const e of log.events) {
      if (e.type === 'progress') addPoint(e.data.rig_elapsed_s, e.data.estimated_log_rmse);
      else if (e.type === 'quality' || e.type === 'class' || e.type === 'error') onEvent(id, e.type, e.data);
    }
  } catch (e) {
    /* no log yet */
  }
}

async function follow(id) {
  if (stream && stream.id === id && !stream.final) return;
  if (stream) stream.ctrl.abort();
  stream = { id, ctrl: new AbortController(), final: false };
  if (plot.id !== id) {
    plot = { id, pts: [] };
    $('warnings').replaceChildren();
    clearImage($('preview'));
    drawPlot();
  }
  await backfill(id);
  readStream(stream);
}

async function readStream(st) {
  try {
    const r = await fetch(`/api/v1/scans/${st.id}/events`, { headers: authHeaders(), signal: st.ctrl.signal });
    if (r.status === 401) {
      await askToken();
      return readStream(st);
    }
    const rd = r.body.getReader();
    const dec = new TextDecoder();
    let buf = '';
    for (;;) {
      const { value, done } = await rd.read();
      if (done) break;
      buf += dec.decode(value, { stream: true });
      let i;
      while ((i = buf.indexOf('\n\n')) >= 0) {
        const frame = buf.slice(0, i);
        buf = buf.slice(i + 2);
        let type = 'message', data = '';
        for (const line of frame.split('\n')) {
          if (line.startsWith('event:')) type = line.slice(6).trim();
          else if (line.startsWith('data:')) data += line.slice(5).trim();
        }
        if (data) {
          try {
            onEvent(st.id, type, JSON.parse(data));
          } catch (e) {
            /* a keep-alive comment or a torn frame */
          }
        }
      }
    }
  } catch (e) {
    if (st.ctrl.signal.aborted) return;
  }
  /* the stream ended before the scan did (btfd restarted): again */
  if (!st.final && !st.ctrl.signal.aborted && stream === st) setTimeout(() => {
    if (!st.final && !st.ctrl.signal.aborted && stream === st) readStream(st);
  }, 2000);
}

async function command(cmd) {
  if (!shown) return;
  if (cmd === 'abort' && !(await confirmAction(`Abort scan ${shown.id}? Its frames are kept, but it will not finish.`)))
    return;
  try {
    await apiJson(`/api/v1/scans/${shown.id}/${cmd}`, { method: 'POST' });
    $('run-message').textContent = `${cmd} requested`;
  } catch (e) {
    $('run-message').textContent = `${cmd}: ${e.message}`;
  }
}

/* ---- submit and batches ----------------------------------------------------------- */

const FIELDS = ['sample', 'class', 'code', 'rotations', 'n_s', 'final_fit', 'target_log_rmse', 'stop_gain', 'budget_s', 'noise_seed'];

function clearErrors() {
  for (const f of FIELDS) $('err-' + f).textContent = '';
  $('err-form').textContent = '';
}

/* The API names the field it refuses ("field 'n_s' must be ..."): the
 * message goes beside that field, else under the form. */
function showFieldError(message) {
  const m = /field '?([a-z_]+)'?/.exec(message) || /'([a-z_]+)'/.exec(message);
  const f = m && FIELDS.includes(m[1]) ? m[1] : null;
  const target = $(f ? 'err-' + f : 'err-form');
  target.textContent = message;
  if (f) $('f-' + f).setAttribute('aria-invalid', 'true');
  return f;
}

function scanBody() {
  const body = {};
  for (const f of FIELDS) {
    const v = $('f-' + f).value.trim();
    $('f-' + f).removeAttribute('aria-invalid');
    if (v === '') continue;
    if (f === 'rotations') body[f] = v.split(/[\s,]+/).filter((x) => x).map((x) => (/^\d+$/.test(x) ? Number(x) : x));
    else if (['n_s', 'noise_seed'].includes(f)) body[f] = /^-?\d+$/.test(v) ? Number(v) : v;
    else if (['target_log_rmse', 'stop_gain', 'budget_s'].includes(f)) body[f] = isFinite(Number(v)) ? Number(v) : v;
    else body[f] = v;
  }
  /* a stop rule is the early stop's: without early_stop btfd would keep it
   * and never apply it */
  if (body.target_log_rmse !== undefined || body.stop_gain !== undefined) body.early_stop = true;
  return body;
}

async function submitScan(ev) {
  ev.preventDefault();
  clearErrors();
  try {
    const r = await apiJson('/api/v1/scans', { method: 'POST', json: scanBody() });
    $('err-form').textContent = '';
    $('submit-btn').dataset.last = r.id;
    $('f-sample').value = '';
    refreshLists();
    poll();
  } catch (e) {
    const f = showFieldError(e.message);
    if (f) $('f-' + f).focus();
  }
}

async function submitBatch(ev) {
  ev.preventDefault();
  $('err-batch').textContent = '';
  const start = $('b-start').value;
  const samples = $('b-samples').value.split('\n').map((s) => s.trim()).filter((s) => s);
  const body = {
    start_at: start ? new Date(start).toISOString().replace(/\.\d+Z$/, 'Z') : undefined,
    missed: $('b-missed').value,
    scans: samples.map((sample) => ({ sample })),
  };
  try {
    await apiJson('/api/v1/batches', { method: 'POST', json: body });
    $('b-samples').value = '';
    refreshLists();
  } catch (e) {
    $('err-batch').textContent = e.message;
  }
}

async function renderBatches() {
  const b = await apiJson('/api/v1/batches');
  const tb = $('batch-table').tBodies[0];
  const key = JSON.stringify(b.batches);
  if (tb.dataset.key === key) return;
  tb.dataset.key = key;
  tb.replaceChildren();
  for (const x of b.batches)
    tb.append(el('tr', { 'data-id': x.id }, el('td', {}, x.id), el('td', {}, x.start_at || ''),
      el('td', {}, x.missed || ''), el('td', {}, x.state || '')));
}

async function loadClasses() {
  try {
    const c = await apiJson('/api/v1/classes');
    const sel = $('f-class');
    sel.replaceChildren(el('option', { value: '' }, `(btfd's default: ${c.default})`),
      el('option', { value: 'auto' }, 'auto (the frames choose)'));
    for (const k of c.classes)
      sel.append(el('option', { value: k.name }, `${k.name} (${k.kind}${k.state ? ', ' + k.state : ''})`));
  } catch (e) {
    /* the form still works with the default class */
  }
}

/* ---- history ---------------------------------------------------------------------- */

let hist = { cursors: [null], page: 0, next: null };

async function renderHistory() {
  const state = $('h-state').value;
  const before = hist.cursors[hist.page];
  const q = new URLSearchParams({ limit: '10' });
  if (state) q.set('state', state);
  if (before) q.set('before', before);
  const r = await apiJson('/api/v1/scans?' + q);
  hist.next = r.scans.length === 10 ? r.scans[9].id : null;
  const filt = $('h-sample').value.trim().toLowerCase();
  const tb = $('history-table').tBodies[0];
  /* redrawn only when it changed: a row keeps the focus and the pointer
   * across the refreshes */
  const key = JSON.stringify([filt, r.scans.map((s) => [s.id, s.state, s.message, s.rig_elapsed_s])]);
  if (tb.dataset.key === key) return;
  tb.dataset.key = key;
  const had = document.activeElement && tb.contains(document.activeElement)
    ? document.activeElement.dataset.id : null;
  tb.replaceChildren();
  for (const s of r.scans) {
    if (filt && !s.sample.toLowerCase().includes(filt)) continue;
    const tr = el('tr', { class: 'click', tabindex: '0', 'data-id': s.id,
      onclick: () => openDetail(s.id),
      onkeydown: (e) => { if (e.key === 'Enter') openDetail(s.id); } },
      el('td', {}, s.id), el('td', {}, s.sample), el('td', {}, s.state), el('td', {}, s.class || ''),
      el('td', {}, clock(s.rig_elapsed_s)), el('td', {}, s.message || ''));
    tb.append(tr);
    if (s.id === had) tr.focus();
  }
  $('h-older').disabled = !hist.next;
  $('h-newer').disabled = hist.page === 0;
}

function refreshLists() {
  renderHistory().catch(() => {});
  renderBatches().catch(() => {});
}

/* ---- scan detail and the result viewer --------------------------------------------- */

let detail = null; // { id, view, led, cam, rot }

async function openDetail(id) {
  const s = await apiJson(`/api/v1/scans/${id}`);
  detail = { id, view: null, led: 0, cam: 0, rot: 0 };
  $('detail').hidden = false;
  $('d-id').textContent = id;
  $('d-sample').textContent = s.sample;
  $('d-state').textContent = s.state;
  $('d-message').textContent = s.message || '';
  $('d-download').disabled = !s.has_result;
  $('d-quality').tBodies[0].replaceChildren();
  $('d-score').textContent = '—';
  $('viewer').hidden = !s.has_result;
  const log = await apiJson(`/api/v1/scans/${id}/log`);
  const ol = $('d-events');
  ol.replaceChildren();
  for (const e of log.events.slice(-400))
    ol.append(el('li', {}, `${new Date(e.t * 1000).toISOString().slice(11, 19)} ${e.type} ${JSON.stringify(e.data)}`));
  if (s.has_result) await openViewer(id);
  $('detail').scrollIntoView();
}

async function openViewer(id) {
  const v = await apiJson(`/api/v1/scans/${id}/view`);
  detail.view = v;
  const q = (v.meta && v.meta.quality) || {};
  const tb = $('d-quality').tBodies[0];
  const row = (k, val) => tb.append(el('tr', {}, el('th', {}, k), el('td', {}, val)));
  row('verdict', q.verdict || '—');
  for (const w of q.warnings || []) row('warning', w);
  row('estimated log-RMSE', num(q.estimated_log_rmse));
  row('saturated samples', q.saturated ?? '—');
  row('clamped entries', q.clamped ?? '—');
  row('unconverged texels', q.unconverged_texels ?? '—');
  row('fit', `${v.meta && v.meta.fit ? v.meta.fit : v.model}, d = ${v.d}`);
  if (v.truth) {
    $('d-score').textContent = 'scoring…';
    apiJson(`/api/v1/scans/${id}/score`).then((m) => {
      $('d-score').textContent = `log-RMSE ${num(m.log_rmse, 4)}, mean relative ${num(m.mean_rel, 4)}, ` +
        `PSNR ${num(m.psnr_tm, 4)} dB over ${m.n} entries`;
    }).catch((e) => { $('d-score').textContent = e.message; });
  } else {
    $('d-score').textContent = 'the truth is known only on the simulated rig';
  }
  const cam = $('v-cam'), rot = $('v-rot');
  cam.replaceChildren(...Array.from({ length: v.rig.n_cam }, (_, i) => el('option', { value: i }, `camera ${i}`)));
  rot.replaceChildren(...v.rig.rot_deg.map((d, i) => el('option', { value: i }, `${i}: ${num(d, 3)}°`)));
  $('v-truth-fig').hidden = !v.truth;
  $('v-error-fig').hidden = !v.truth;
  drawDome(v.rig);
  await renderView();
}

function drawDome(rig) {
  const g = $('dome');
  g.replaceChildren(svg('circle', { class: 'rim', cx: 0, cy: 0, r: 1.02 }));
  rig.led_dir.forEach((d, i) => {
    const c = svg('circle', { class: 'led' + (i === detail.led ? ' on' : ''), cx: d[0], cy: -d[1], r: 0.035,
      tabindex: i === detail.led ? '0' : '-1', 'data-led': i, role: 'button', 'aria-label': `LED ${i}` });
    c.addEventListener('click', () => pickLed(i));
    c.addEventListener('keydown', (e) => {
      const n = rig.n_led;
      if (e.key === 'ArrowRight' || e.key === 'ArrowUp') { e.preventDefault(); pickLed((i + 1) % n, true); }
      else if (e.key === 'ArrowLeft' || e.key === 'ArrowDown') { e.preventDefault(); pickLed((i + n - 1) % n, true); }
    });
    g.append(c);
  });
}

function pickLed(i, focus) {
  detail.led = i;
  for (const c of $('dome').querySelectorAll('.led')) {
    const on = Number(c.dataset.led) === i;
    c.classList.toggle('on', on);
    c.setAttribute('tabindex', on ? '0' : '-1');
    if (on && focus) c.focus();
  }
  $('v-led').textContent = String(i);
  renderView();
}

let viewSeq = 0;
async function renderView() {
  if (!detail || !detail.view) return;
  const seq = ++viewSeq;
  const ev = Number($('v-ev').value);
  $('v-ev-text').textContent = `${ev > 0 ? '+' : ''}${ev} EV`;
  const base = `/api/v1/scans/${detail.id}/render?led=${detail.led}&cam=${$('v-cam').value}&rot=${$('v-rot').value}&ev=${ev}`;
  try {
    await showImage($('v-result'), base);
    if (seq !== viewSeq) return;
    if (detail.view.truth) {
      await showImage($('v-truth'), base + '&of=truth');
      await showImage($('v-error'), base + '&of=error');
    }
    $('v-result').dataset.led = String(detail.led);
  } catch (e) {
    $('d-message').textContent = 'viewer: ' + e.message;
  }
}

async function download() {
  if (!detail) return;
  const r = await api(`/api/v1/scans/${detail.id}/result`);
  if (!r.ok) return;
  const url = URL.createObjectURL(await r.blob());
  const a = el('a', { href: url, download: `${$('d-sample').textContent}-${detail.id}.exr` });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/* ---- wiring ---------------------------------------------------------------------- */

function start() {
  $('submit-form').addEventListener('submit', submitScan);
  $('batch-form').addEventListener('submit', submitBatch);
  $('btn-pause').addEventListener('click', () => command('pause'));
  $('btn-resume').addEventListener('click', () => command('resume'));
  $('btn-stop').addEventListener('click', () => command('stop'));
  $('btn-abort').addEventListener('click', () => command('abort'));
  $('run-id').addEventListener('click', (e) => { e.preventDefault(); if (shown) openDetail(shown.id); });
  $('queue-clear').addEventListener('click', async () => {
    if (!(await confirmAction('Remove every queued scan from the queue?'))) return;
    try {
      await apiJson('/api/v1/queue/clear', { method: 'POST' });
      poll();
      refreshLists();
    } catch (e) {
      alertError('clear', e);
    }
  });
  $('h-state').addEventListener('change', () => { hist = { cursors: [null], page: 0, next: null }; renderHistory(); });
  $('h-sample').addEventListener('input', () => renderHistory());
  $('h-older').addEventListener('click', () => {
    if (!hist.next) return;
    hist.cursors[hist.page + 1] = hist.next;
    hist.page++;
    renderHistory();
  });
  $('h-newer').addEventListener('click', () => { if (hist.page > 0) { hist.page--; renderHistory(); } });
  $('d-close').addEventListener('click', () => { $('detail').hidden = true; detail = null; });
  $('d-download').addEventListener('click', download);
  $('v-cam').addEventListener('change', renderView);
  $('v-rot').addEventListener('change', renderView);
  $('v-ev').addEventListener('input', renderView);
  $('token-change').addEventListener('click', () => askToken('Enter the token for this tab.'));
  $('btn-pause').disabled = $('btn-resume').disabled = $('btn-stop').disabled = $('btn-abort').disabled = true;
  const d = new Date(Date.now() + 3600e3);
  d.setSeconds(0, 0);
  $('b-start').value = new Date(d.getTime() - d.getTimezoneOffset() * 60e3).toISOString().slice(0, 19);
  drawPlot();
  loadClasses();
  poll();
  setInterval(poll, POLL_MS);
  setInterval(refreshLists, 5000);
}

document.addEventListener('DOMContentLoaded', start);
