// The facesynth editor (paper §8): builds the controls from GET v1/model, keeps the page
// state as one request (state.js), sends it (api.js), shows the answer (viewer.js).

import './style.css';
import * as S from './state.js';
import { getJson, postGlb, ProblemError, ResponseCache, Scheduler, apiKey, setApiKey, errorText, retryable } from './api.js';
import { glbJsonText, provenanceOf } from './glb.js';
import { Viewer, parseGlb, disposeMesh } from './viewer.js';
import { ThumbRenderer, thumbRequest } from './thumbs.js';
import { orbitStepOf, shortcutOf } from './keys.js';
import { unitSymbol, withUnit } from './format.js';

const $ = (id) => document.getElementById(id);
const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === 'class') e.className = v;
    else if (k === 'text') e.textContent = v;
    else e.setAttribute(k, v === true ? '' : v);
  }
  e.append(...children);
  return e;
};
const FEATURE_NAMES = { eyes: 'Eyes', nose: 'Nose', mouth: 'Mouth', chin: 'Chin' };
const PLURALS = { eyes: 'eyes', nose: 'noses', mouth: 'mouths', chin: 'chins' };
const HISTORY_LIMIT = 500;

// Test and debugging hook (the e2e test reads it; nothing in the page depends on it).
const hook = (window.__facesynth = { ready: false, renders: 0, responses: 0, errors: 0, thumbs: { done: 0, total: 0 }, timings: {} });

const app = {
  model: null,
  history: [], // committed states
  index: -1,
  discarded: null, // { key, states }: the redo states the last commit dropped
  current: null, // the state on the controls (committed, or live while dragging)
  shown: null, // { state, res, provenance, draft }
  resolvedByKey: new Map(),
  lastResolved: {}, // of the face on screen: for showing completed values only, never baked
  held: [], // operations waiting for the current state's face (see act)
  failedKey: null,
  slowTimer: null,
  wide: new Set(), // features whose sliders span the accepted range
  controls: new Map(), // control id -> { kind, feature, spec, range, number, row, err }
  errorTargets: [],
  // While dragging: level 1 (8.7 k triangles, 0.4 MB instead of 1.1 MB). PNG, not JPEG:
  // the service encodes PNG faster (measured about 15 ms a face against 25 ms for JPEG).
  draftOutput: { level: 1, texture: { format: 'png' } },
  finalOutput: { level: 2, texture: { format: 'png' } },
};
const cache = new ResponseCache(32);

let viewer;
let scheduler;

// ---------------------------------------------------------------- history

const committed = () => app.history[app.index];
/** The resolved values answered for exactly this state, or undefined when its face has not
 * arrived. Only these may be baked into a new state. */
const resolvedFor = (state) => app.resolvedByKey.get(S.stateKey(state));
/** For showing completed values on the sliders: this state's, else the face on screen's. */
const shownResolved = (state) => resolvedFor(state) ?? app.lastResolved;

/** Resolved values fit to be sent back (baked): inside the accepted ranges. The service
 * holds its random draws to those ranges (docs/api.md), so this clamp is only a guard
 * (against rounding, or a bundle whose ranges differ from the page's model). */
function bakeable(resolved) {
  const out = {};
  for (const f of app.model?.features ?? []) {
    const r = resolved?.[f.id];
    if (!r) continue;
    const clampAll = (values, specs) => {
      if (!values) return values;
      const o = { ...values };
      for (const x of specs) {
        if (typeof o[x.id] === 'number' && x.accepted) o[x.id] = Math.min(x.accepted.max, Math.max(x.accepted.min, o[x.id]));
      }
      return o;
    };
    out[f.id] = { ...r, measurements: clampAll(r.measurements, f.measurements), attributes: clampAll(r.attributes, f.attributes) };
  }
  return out;
}
/** What an operation on `state` may bake: its own resolved values, or, before its face has
 * arrived, a stand-in that throws S.ResolvedMissing when read (see act). */
function bakeFor(state) {
  const r = resolvedFor(state);
  return r ? bakeable(r) : S.missingResolved();
}

/** Runs the operation `(committed state, its bakeable resolved values) -> new state` and
 * commits the result. An operation that needs the resolved values before the committed
 * state's face has arrived is held, and so is every later one (in order): they are
 * replayed when that face arrives (replayHeld), never baked from another face. */
function act(op) {
  if (app.held.length === 0 && tryOp(op)) return;
  app.held.push(op);
  setStatus('Waiting for the current face before applying the change…');
}

function tryOp(op) {
  const base = committed();
  let next;
  try {
    next = op(base, bakeFor(base));
  } catch (err) {
    if (err instanceof S.ResolvedMissing) return false;
    throw err;
  }
  if (next) commit(next);
  return true;
}

function replayHeld() {
  while (app.held.length && tryOp(app.held[0])) app.held.shift();
}

function dropHeld() {
  app.held = [];
}

function commit(state) {
  const top = committed();
  if (top && S.stateKey(top) === S.stateKey(state)) {
    show(state, false);
    return;
  }
  // the redo states this commit discards (given back if the service refuses it: rollBack)
  app.discarded = { key: S.stateKey(state), states: app.history.slice(app.index + 1) };
  app.history = app.history.slice(0, app.index + 1);
  app.history.push(state);
  if (app.history.length > HISTORY_LIMIT) app.history.shift();
  app.index = app.history.length - 1;
  show(state, false);
}

function preview(state) {
  show(state, true);
}

function undo() {
  dropHeld();
  if (app.index <= 0) return;
  app.index--;
  show(committed(), false);
}

function redo() {
  dropHeld();
  if (app.index >= app.history.length - 1) return;
  app.index++;
  show(committed(), false);
}

function show(state, draft) {
  app.current = state;
  if (!draft) writeHash();
  app.failedKey = null;
  clearErrors();
  hideRetry();
  renderControls();
  updateDownload();
  scheduler.request({ state, draft });
}

/** A refused committed state leaves the history: the controls go back to the state before
 * it (the message stays), so that the next edit does not send the refused value again. */
function rollBack(state) {
  const key = S.stateKey(state);
  if (app.index <= 0 || S.stateKey(committed()) !== key) return;
  app.history.splice(app.index, 1);
  app.index--;
  if (app.discarded?.key === key && app.index === app.history.length - 1) app.history.push(...app.discarded.states);
  app.discarded = null;
  app.current = committed();
  writeHash();
  renderControls();
  updateDownload();
  const shown = app.shown;
  if (!shown || shown.draft || S.stateKey(shown.state) !== S.stateKey(app.current)) scheduler.request({ state: app.current, draft: false });
}

// ---------------------------------------------------------------- the state in the URL

// The committed state is kept in location.hash (S.stateToHash), so that a reload brings it
// back and the address is a link to the face. history.replaceState: no history entry per
// edit, and no hashchange event. At most one write per HASH_MS (browsers refuse, or
// throttle, many replaceState calls in a row; holding an arrow key on a slider commits
// many states): the first at once, the last when the time is up.
const HASH_MS = 300;
const hashWriter = { timer: null, last: -Infinity };
function writeHash() {
  if (hashWriter.timer) return;
  const wait = hashWriter.last + HASH_MS - performance.now();
  if (wait <= 0) writeHashNow();
  else hashWriter.timer = setTimeout(writeHashNow, wait);
}
function writeHashNow() {
  hashWriter.timer = null;
  hashWriter.last = performance.now();
  const state = committed();
  if (!state) return;
  const h = S.stateToHash(state);
  const url = `${location.pathname}${location.search}${h ? `#${h}` : ''}`;
  if (url === `${location.pathname}${location.search}${location.hash}`) return;
  try {
    history.replaceState(history.state, '', url);
  } catch {
    /* refused (too many calls): the next commit writes it */
  }
}

/** The state the address holds: a state, null (none), or { error } (a fragment that claims a
 * state and is not one). */
function stateFromLocation() {
  try {
    return S.stateFromHash(location.hash);
  } catch (err) {
    return { error: `The link's face could not be restored (${err.message}).` };
  }
}

/** A fragment typed or pasted into the address bar (no reload): restored like pasted
 * provenance. */
function onHashChange() {
  const st = stateFromLocation();
  if (!st) return;
  if (st.error) {
    showError({ where: 'global' }, st.error);
    writeHash(); // back to the state on the controls
    return;
  }
  if (S.stateKey(st) === S.stateKey(committed())) return;
  act(() => st);
  if (!app.held.length) setStatus('Restored from the link.');
}

/** Download is for the final face of the state on the controls, nothing else. */
function updateDownload() {
  const s = app.shown;
  const ok = !!s && !s.draft && !!app.current && S.stateKey(s.state) === S.stateKey(app.current);
  const btn = $('download');
  btn.disabled = !ok;
  if (ok) btn.removeAttribute('title');
  else btn.title = 'Available once the face for the current settings is shown';
}

// "Synthesizing…" (and aria-busy on the view) when a final request has been out 250 ms.
const SLOW_MS = 250;
function startSlow(isCurrent) {
  clearTimeout(app.slowTimer);
  app.slowTimer = setTimeout(() => {
    app.slowTimer = null;
    if (!isCurrent()) return;
    setStatus('Synthesizing…');
    $('view').setAttribute('aria-busy', 'true');
  }, SLOW_MS);
}
function endSlow() {
  clearTimeout(app.slowTimer);
  app.slowTimer = null;
  $('view').removeAttribute('aria-busy');
}

// ---------------------------------------------------------------- requests

async function send(job, signal, isCurrent) {
  const body = S.toBody(job.state, job.draft ? app.draftOutput : app.finalOutput);
  let res = cache.get(body);
  const fromCache = !!res;
  if (!res) {
    if (!job.draft) startSlow(isCurrent);
    res = await postGlb(S.endpoint(job.state), body, signal);
    cache.set(body, res);
  }
  if (!isCurrent()) return null;
  const provenance = provenanceOf(res.bytes);
  const t0 = performance.now();
  const mesh = await parseGlb(res.bytes);
  hook.timings.parse = performance.now() - t0;
  return { res, provenance, mesh, fromCache };
}

// `result` is never null here: send() answers null only for a stale job, and a stale job
// stays stale (the scheduler's sequence numbers only grow), so it goes to onDrop.
function onResult(job, result) {
  hook.responses++;
  const { res, provenance, mesh, fromCache } = result;
  endSlow();
  viewer.setMesh(mesh);
  app.shown = { state: job.state, res, provenance, draft: job.draft };
  const resolved = provenance?.resolved?.features ?? {};
  app.lastResolved = resolved;
  app.resolvedByKey.set(S.stateKey(job.state), resolved);
  if (app.resolvedByKey.size > 1000) app.resolvedByKey.delete(app.resolvedByKey.keys().next().value);
  renderControls();
  const mb = (res.bytes.byteLength / 1e6).toFixed(2);
  const level = job.draft ? app.draftOutput.level : app.finalOutput.level;
  $('rtt').textContent = fromCache
    ? `from memory (level ${level}, ${mb} MB)`
    : `round trip ${Math.round(res.ms)} ms (level ${level}, ${mb} MB)`;
  updateDownload();
  if (!job.draft) {
    $('provenance').textContent = JSON.stringify(provenance, null, 2);
    setStatus(`Face shown: ${describe(job.state)}.`);
  }
  // operations held for this state's resolved values
  if (app.held.length && S.stateKey(job.state) === S.stateKey(committed())) replayHeld();
}

function onDrop(result) {
  if (result?.mesh) disposeMesh(result.mesh);
}

function onError(job, err) {
  hook.errors++;
  endSlow();
  app.failedKey = S.stateKey(job.state);
  if (askForKey(err)) return;
  if (err instanceof ProblemError && err.status === 503 && !job.retried) {
    setStatus(`The service is busy; trying again…`);
    setTimeout(() => {
      if (app.current === job.state) scheduler.request({ ...job, draft: false, retried: true });
    }, Math.min(Math.max(err.retryAfter, 0.3), 3) * 1000);
    return;
  }
  const where = err instanceof ProblemError ? S.locatePointer(job.state, err.pointer) : { where: 'global' };
  const what = errorText(err);
  showError(where, what);
  setStatus(`The face was not updated: ${what}`);
  if (!job.draft) dropHeld();
  // the same request may work later (no answer, a 5xx): offered again
  if (!job.draft && retryable(err)) offerRetry(() => show(app.current, false));
  // the request itself is wrong: it must not stay in the history
  if (!job.draft && err instanceof ProblemError && [400, 404, 422].includes(err.status)) rollBack(job.state);
  else updateDownload();
}

/** On a 401: shows the API key box and says why (the key sent was refused, or one is
 * needed). True when it was a 401. */
function askForKey(err) {
  if (!(err instanceof ProblemError && err.status === 401)) return false;
  $('api-key-group').hidden = false;
  const text = errorText(err);
  showError({ where: 'global' }, text);
  setStatus(text);
  $('api-key').focus({ preventScroll: true });
  return true;
}

/** Shows the Retry button (next to the status); `action` runs on its click. Hidden again
 * by the next request (show). Returns a promise of that click. */
function offerRetry(action) {
  const btn = $('retry');
  btn.hidden = false;
  return new Promise((resolve) => {
    btn.onclick = () => {
      btn.hidden = true;
      btn.onclick = null;
      resolve();
      action?.();
    };
  });
}
function hideRetry() {
  $('retry').hidden = true;
  $('retry').onclick = null;
}

function describe(state) {
  const sp = S.synthPart(state);
  const parts = [S.isExampleBase(sp.base) ? `base ${sp.base}` : 'average base'];
  const edited = Object.keys(sp.features ?? {});
  if (edited.length) parts.push(`edited ${edited.join(', ')}`);
  const rnd = S.randomFeatures(sp);
  if (rnd.length) parts.push(`random ${rnd.length === 4 ? 'face' : rnd.join(', ')} (seed ${sp.random.seed})`);
  if (state.kind === 'transfer') {
    for (const it of state.request.features) parts.push(`${it.feature} from ${it.from.preset ?? it.from.example}`);
  }
  return parts.join('; ');
}

// ---------------------------------------------------------------- errors and status

function setStatus(text) {
  $('status').textContent = text;
}

function clearErrors() {
  for (const { err, inputs } of app.errorTargets) {
    err.textContent = '';
    for (const input of inputs) input?.removeAttribute('aria-invalid');
  }
  app.errorTargets = [];
  $('error').textContent = '';
}

function errorTarget(where) {
  const byId = (errId, inputId) => ({ err: $(errId), inputs: inputId ? [$(inputId), $(`n-${inputId}`)].filter(Boolean) : [] });
  switch (where.where) {
    case 'measurement':
    case 'attribute': {
      const id = `${where.where === 'measurement' ? 'm' : 'a'}-${where.feature}-${where.id}`;
      if (app.controls.has(id)) return byId(`err-${id}`, id);
      return byId(`err-feature-${where.feature}`);
    }
    case 'caricature':
      return byId(`err-c-${where.feature}`, `c-${where.feature}`);
    case 'feature':
      return byId(`err-feature-${where.feature}`);
    case 'base':
      return byId('err-base', 'base');
    case 'seed':
      return byId('err-seed', 'seed');
    case 'transfer':
      return byId('err-import');
    default:
      return null;
  }
}

function showError(where, message) {
  const t = errorTarget(where);
  if (t?.err) {
    t.err.textContent = message;
    for (const input of t.inputs) input.setAttribute('aria-invalid', 'true');
    app.errorTargets.push(t);
    const details = t.err.closest('details');
    if (details) details.open = true;
  }
  $('error').textContent = message;
}

function localError(errId, message) {
  const err = $(errId);
  err.textContent = message;
  app.errorTargets.push({ err, inputs: [] });
}

// ---------------------------------------------------------------- building the controls

const pct = (v, lo, hi) => (hi > lo ? ((v - lo) / (hi - lo)) * 100 : 50);
const decimals = (spec) => (spec.kind === 'attribute' ? 3 : spec.kind === 'caricature' ? 2 : 1);
const stepOf = (spec) => (spec.kind === 'attribute' ? 0.005 : spec.kind === 'caricature' ? 0.05 : spec.unit === 'degrees' ? 0.5 : 0.1);

function sliderRow(id, label, spec, feature) {
  const range = el('input', { type: 'range', id, step: stepOf(spec), 'aria-describedby': `err-${id}` });
  const number = el('input', { type: 'number', id: `n-${id}`, step: 'any', class: 'num', 'aria-describedby': `err-${id}` });
  const track = el('div', { class: 'slider' }, range);
  const row = el(
    'div',
    { class: 'row' },
    el('label', { for: id, text: label, title: spec.title ?? label }),
    track,
    el('label', { for: `n-${id}`, class: 'sr-only', text: `${label}${spec.unit ? `, ${spec.unit}` : ''}, exact value` }),
    number,
    el('span', { class: 'unit', text: unitSymbol(spec.unit) }),
    el('p', { class: 'err', id: `err-${id}` }),
  );
  if (spec.mean !== undefined) {
    const dl = el('datalist', { id: `dl-${id}` }, el('option', { value: spec.mean, label: 'mean' }));
    track.append(dl);
    range.setAttribute('list', `dl-${id}`);
  }
  const c = { id, spec, feature, range, number, row, track };
  app.controls.set(id, c);
  range.addEventListener('input', () => {
    // a draft needs the committed state's resolved values when it bakes (a transferred
    // feature): before they arrive there is no draft, and the release is held (act)
    const base = committed();
    try {
      preview(apply(base, bakeFor(base), c, Number(range.value)));
    } catch (err) {
      if (!(err instanceof S.ResolvedMissing)) throw err;
    }
  });
  range.addEventListener('change', () => {
    const v = Number(range.value);
    act((base, res) => apply(base, res, c, v));
  });
  number.addEventListener('change', () => {
    const v = Number(number.value);
    if (number.value.trim() === '' || !Number.isFinite(v)) {
      localError(`err-${id}`, 'Enter a number.');
      return;
    }
    const refused = outOfRange(c.spec, v);
    if (refused) {
      // not committed: the service would refuse it (422), and the state would keep it
      clearErrors();
      showError(whereOf(c), refused);
      setStatus(`The face was not updated: ${refused}`);
      return;
    }
    act((base, res) => apply(base, res, c, v));
  });
  // a refused value typed in the box goes when the box is left
  number.addEventListener('blur', () => renderControls());
  return row;
}

/** The state with control c set to v, from `base` (the committed state: drags don't pile up). */
function apply(base, res, c, v) {
  if (c.spec.kind === 'measurement') return S.setMeasurement(base, res, c.feature, c.spec.id, v);
  if (c.spec.kind === 'attribute') return S.setAttribute(base, res, c.feature, c.spec.id, v);
  return S.setCaricature(base, res, c.feature, v);
}

const whereOf = (c) => (c.spec.kind === 'caricature' ? { where: 'caricature', feature: c.feature } : { where: c.spec.kind, feature: c.feature, id: c.spec.id });

/** The message for a value outside the range GET v1/model accepts (`accepted`; for the
 * caricature (0, 4]), or null when it is inside. The bounds are shown rounded inwards. */
function outOfRange(spec, v) {
  const acc = spec.valid ?? spec.accepted;
  if (!acc) return null;
  const low = acc.exclusiveMin ? v > acc.min : v >= acc.min;
  if (low && v <= acc.max) return null;
  const d = decimals(spec);
  const f = 10 ** d;
  const lo = acc.exclusiveMin ? `above ${acc.min}` : `from ${(Math.ceil(acc.min * f - 1e-9) / f).toFixed(d)}`;
  const hi = `${acc.exclusiveMin ? 'at most' : 'to'} ${withUnit((Math.floor(acc.max * f + 1e-9) / f).toFixed(d), spec.unit)}`;
  return `${spec.label ?? spec.id} (${spec.id}) must be ${lo} ${acc.exclusiveMin ? 'and ' : ''}${hi}: ${v} is outside the accepted range.`;
}

/** The caricature factor's range: from GET v1/model when it gives one, else the API's (0, 4]. */
function caricatureSpec(model, f) {
  const given = f.caricature?.accepted ?? model.caricature?.accepted;
  const valid = given ? { min: given.min, max: given.max, exclusiveMin: given.exclusiveMin ?? given.min <= 0 } : { min: 0, max: 4, exclusiveMin: true };
  const step = stepOf({ kind: 'caricature' });
  const lo = valid.exclusiveMin ? valid.min + step : valid.min; // the slider's lowest accepted stop
  return { kind: 'caricature', id: 'caricature', label: 'Caricature', min: lo, max: valid.max, mean: 1, accepted: { min: lo, max: valid.max }, valid };
}

function buildFeature(f) {
  const name = FEATURE_NAMES[f.id] ?? f.id;
  const lower = name.toLowerCase();
  const section = el('details', { class: 'feature', id: `feature-${f.id}`, open: true });
  section.append(
    el('summary', {}, el('h2', { text: name }), el('span', { class: 'badge', id: `badge-${f.id}` })),
  );
  const tools = el('div', { class: 'feature-tools' });
  const rnd = el('button', { type: 'button', id: `random-${f.id}`, text: `Random ${lower}` });
  const reset = el('button', { type: 'button', id: `reset-${f.id}`, text: `Reset ${lower}` });
  const wide = el('input', { type: 'checkbox', id: `wide-${f.id}` });
  tools.append(rnd, reset, el('span', { class: 'check' }, wide, el('label', { for: `wide-${f.id}`, text: 'Sliders over the accepted range' })));
  rnd.addEventListener('click', () => {
    const seed = newSeed();
    act((base, res) => S.randomFeature(base, res, f.id, seed));
  });
  reset.addEventListener('click', () => act((base, res) => S.resetFeature(base, res, f.id)));
  wide.addEventListener('change', () => {
    if (wide.checked) app.wide.add(f.id);
    else app.wide.delete(f.id);
    renderControls();
  });
  section.append(tools, el('p', { class: 'err', id: `err-feature-${f.id}` }));

  const shape = el('fieldset', { class: 'group-shape' }, el('legend', { text: 'Shape' }));
  for (const m of f.measurements) {
    shape.append(sliderRow(`m-${f.id}-${m.id}`, m.label, { ...m, kind: 'measurement', title: `${m.label} (${unitSymbol(m.unit)}; landmarks ${m.landmarks?.join('–')})` }, f.id));
  }
  shape.append(sliderRow(`c-${f.id}`, 'Caricature', caricatureSpec(app.model, f), f.id));
  const texture = el('fieldset', { class: 'group-texture' }, el('legend', { text: 'Texture' }));
  for (const a of f.attributes) {
    texture.append(sliderRow(`a-${f.id}-${a.id}`, a.label, { ...a, kind: 'attribute' }, f.id));
  }
  const presets = el('fieldset', { class: 'presets' }, el('legend', { text: `Typical ${PLURALS[f.id] ?? `${lower}s`} (import)` }));
  const row = el('div', { class: 'thumbs' });
  for (const p of f.presets ?? []) {
    const short = p.name.split(':')[0];
    const img = el('img', { alt: '', width: 120, height: 96, id: `thumb-${p.id}` });
    const btn = el('button', { type: 'button', class: 'thumb', id: `preset-${p.id}`, title: `${p.name} (${p.members} people)`, 'aria-label': `Import ${p.name}` }, img, el('span', { text: short }));
    btn.addEventListener('click', () => importFrom(f.id, { preset: p.id }));
    row.append(btn);
  }
  presets.append(row);
  section.append(shape, texture, presets);
  return section;
}

function importOptions() {
  return { shape: $('imp-shape').checked, texture: $('imp-texture').checked, mode: $('imp-mode').value };
}

function importFrom(feature, from) {
  const opts = importOptions();
  if (!opts.shape && !opts.texture) {
    clearErrors();
    localError('err-import', 'Choose shape, texture or both to import.');
    return;
  }
  act((base, res) => S.importFeature(base, res, feature, from, opts));
}

function newSeed() {
  return crypto.getRandomValues(new Uint32Array(1))[0];
}

function buildStatic(model) {
  const base = $('base');
  const ex = $('tr-example');
  for (const e of model.examples ?? []) {
    // A bundle built from scans without demographics has null for all three.
    const who = [e.sex, e.age, e.ancestry].filter((v) => v !== null && v !== undefined);
    const text = who.length ? `${e.id} — ${who.join(', ')}` : e.id;
    base.append(el('option', { value: e.id, text }));
    ex.append(el('option', { value: e.id, text }));
  }
  for (const f of model.features) $('tr-feature').append(el('option', { value: f.id, text: FEATURE_NAMES[f.id] ?? f.id }));
  const box = $('features');
  for (const f of model.features) box.append(buildFeature(f));

  const levels = (model.levels ?? []).map((l) => l.level);
  if (levels.length) {
    const max = Math.max(...levels);
    app.finalOutput.level = levels.includes(2) ? 2 : max;
    app.draftOutput.level = levels.includes(1) ? Math.min(1, app.finalOutput.level) : app.finalOutput.level;
  }

  base.addEventListener('change', () => {
    const id = base.value;
    act((s) => S.setBase(s, id));
  });
  $('random').addEventListener('click', () => {
    const seed = newSeed();
    act((s) => S.randomFace(s, seed));
  });
  const useSeed = () => {
    const raw = $('seed').value.trim();
    if (!/^\d+$/.test(raw) || !Number.isSafeInteger(Number(raw))) {
      clearErrors();
      localError('err-seed', `A seed is a whole number from 0 to ${Number.MAX_SAFE_INTEGER}.`);
      return;
    }
    act((s) => S.setSeed(s, Number(raw)));
  };
  $('use-seed').addEventListener('click', useSeed);
  $('seed').addEventListener('keydown', (e) => {
    if (e.key === 'Enter') useSeed();
  });
  $('undo').addEventListener('click', undo);
  $('redo').addEventListener('click', redo);
  $('reset-all').addEventListener('click', () => act((s) => S.resetAll(s)));
  $('download').addEventListener('click', download);
  $('tr-go').addEventListener('click', () => importFrom($('tr-feature').value, { example: $('tr-example').value }));
  $('restore').addEventListener('click', () => restore($('restore-text').value));
  $('restore-file').addEventListener('change', async (e) => {
    const file = e.target.files?.[0];
    if (!file) return;
    try {
      const text = glbJsonText(await file.arrayBuffer());
      if (!JSON.parse(text)?.asset?.extras?.facesynth) throw new Error('this .glb has no facesynth provenance');
      restore(text);
    } catch (err) {
      clearErrors();
      localError('err-restore', err.message);
    }
  });
}

function restore(text) {
  let state;
  try {
    state = S.stateFromProvenance(text);
  } catch (err) {
    clearErrors();
    localError('err-restore', `Cannot restore: ${err.message}`);
    return;
  }
  act(() => state);
  if (!app.held.length) setStatus('Restored from provenance.');
}

function download() {
  const shown = app.shown;
  if (!shown || $('download').disabled) return;
  const url = URL.createObjectURL(new Blob([shown.res.bytes], { type: 'model/gltf-binary' }));
  const a = el('a', { href: url, download: shown.res.filename });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

// ---------------------------------------------------------------- showing the state

function setRange(c, value, completed) {
  const { spec, range, number } = c;
  const wide = app.wide.has(c.feature);
  const acc = spec.accepted ?? { min: spec.min, max: spec.max };
  let lo = wide ? acc.min : spec.min;
  let hi = wide ? acc.max : spec.max;
  if (Number.isFinite(value)) {
    lo = Math.min(lo, Math.max(value, acc.min));
    hi = Math.max(hi, Math.min(value, acc.max));
  }
  if (range.min !== String(lo)) range.min = lo;
  if (range.max !== String(hi)) range.max = hi;
  const shownValue = Number.isFinite(value) ? value : (spec.mean ?? lo);
  if (document.activeElement !== range || Math.abs(Number(range.value) - shownValue) > Number(range.step)) range.value = shownValue;
  if (document.activeElement !== number) number.value = Number.isFinite(value) ? Number(value.toFixed(decimals(spec))) : '';
  const t = c.track.style;
  t.setProperty('--mean', `${pct(spec.mean, lo, hi)}`);
  t.setProperty('--p10', `${pct(spec.p10 ?? spec.mean, lo, hi)}`);
  t.setProperty('--p90', `${pct(spec.p90 ?? spec.mean, lo, hi)}`);
  c.row.classList.toggle('completed', completed);
  range.setAttribute('aria-valuetext', `${withUnit(Number.isFinite(value) ? value.toFixed(decimals(spec)) : '?', spec.unit, { spoken: true })}${completed ? ', completed by the model' : ''}`);
}

function renderControls() {
  const t0 = performance.now();
  renderControlsNow();
  hook.timings.controls = performance.now() - t0;
}

function renderControlsNow() {
  const state = app.current;
  if (!state || !app.model) return;
  const sp = S.synthPart(state);
  const res = shownResolved(state);
  if (document.activeElement !== $('base')) $('base').value = sp.base ?? 'average';
  if (document.activeElement !== $('seed')) $('seed').value = sp.random?.seed ?? '';
  for (const f of app.model.features) {
    const r = res?.[f.id] ?? {};
    for (const m of f.measurements) {
      const spec = S.specifiedMeasurement(state, f.id, m);
      setRange(app.controls.get(`m-${f.id}-${m.id}`), spec ?? r.measurements?.[m.id] ?? m.mean, spec === undefined);
    }
    for (const a of f.attributes) {
      const spec = S.specifiedAttribute(state, f.id, a.id);
      setRange(app.controls.get(`a-${f.id}-${a.id}`), spec ?? r.attributes?.[a.id] ?? a.mean, spec === undefined);
    }
    const car = S.specifiedCaricature(state, f.id);
    setRange(app.controls.get(`c-${f.id}`), car ?? r.caricature ?? 1, car === undefined);
    const items = state.kind === 'transfer' ? state.request.features.filter((it) => it.feature === f.id) : [];
    const from = items.map((it) => `${it.from.preset ?? it.from.example} (${[it.shape !== false && 'shape', it.texture !== false && 'texture'].filter(Boolean).join('+')}, ${it.mode ?? 'measurements'})`);
    const random = S.randomFeatures(sp).includes(f.id);
    const badge = [r.shape ? `shape ${r.shape}` : '', r.texture ? `texture ${r.texture}` : '', random ? 'random' : '', from.length ? `from ${from.join(', ')}` : '']
      .filter(Boolean)
      .join(' · ');
    $(`badge-${f.id}`).textContent = badge;
    for (const p of f.presets ?? []) {
      const active = items.some((it) => it.from.preset === p.id);
      const btn = $(`preset-${p.id}`);
      btn.classList.toggle('active', active);
      if (active) btn.setAttribute('aria-current', 'true');
      else btn.removeAttribute('aria-current');
    }
  }
  $('undo').disabled = app.index <= 0;
  $('redo').disabled = app.index >= app.history.length - 1;
}

// ---------------------------------------------------------------- thumbnails

async function loadThumbnails(model) {
  const presets = model.features.flatMap((f) => (f.presets ?? []).map((p) => ({ ...p, feature: p.feature ?? f.id })));
  hook.thumbs.total = presets.length;
  let renderer;
  try {
    renderer = new ThumbRenderer();
  } catch {
    hook.thumbs.failed = true;
    return; // no second WebGL context: the buttons keep their names
  }
  for (const p of presets) {
    try {
      const { bytes } = await postGlb('v1/transfer', thumbRequest(p), undefined, { 'X-Request-Id': `thumb-${p.id}` });
      $(`thumb-${p.id}`).src = await renderer.render(bytes, p.feature);
      $(`preset-${p.id}`).classList.add('has-image');
    } catch (err) {
      if (err instanceof ProblemError && err.status === 401) break;
    }
    hook.thumbs.done++;
  }
  renderer.dispose();
}

// ---------------------------------------------------------------- keys

// Which element takes which key: keys.js (F, P, R, T only on the view or the body).
const SHORTCUTS = {
  undo: () => undo(),
  redo: () => redo(),
  front: () => viewer.front(),
  profile: () => viewer.profile(),
  'reset-view': () => viewer.resetView(),
  textured: () => {
    $('textured').checked = !$('textured').checked;
    viewer.setTextured($('textured').checked);
  },
};

function onKey(e) {
  const action = shortcutOf(e);
  if (!action) return;
  e.preventDefault();
  SHORTCUTS[action]();
}

/** Arrow keys on the view orbit the head (and do not scroll the page). OrbitControls'
 * own listenToKeyEvents pans on the arrow keys and orbits only with a modifier. */
function onViewKey(e) {
  const step = orbitStepOf(e);
  if (!step) return;
  e.preventDefault();
  viewer.orbit(...step);
}

// ---------------------------------------------------------------- start

// GET v1/model: while the service answers 503 (opening its bundle) it is asked again (up to
// 120 times, after its Retry-After); after any other failure that may pass (no answer, a
// 5xx, 408, 429), again after 0.5, 1, 2 and 4 s; then, or at once for a failure that will
// not pass, the reason and a Retry button. On a 401 it waits for a key.
const MODEL_BACKOFF_S = [0.5, 1, 2, 4];
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function loadModel() {
  let opening = 0;
  let failures = 0;
  for (;;) {
    try {
      const model = await getJson('v1/model');
      $('error').textContent = '';
      return model;
    } catch (err) {
      if (err instanceof ProblemError && err.status === 503 && err.isProblem && /not-ready$/.test(err.problem.type ?? 'not-ready') && opening < 120) {
        opening++;
        setStatus('The service is opening its model bundle…');
        await sleep(Math.min(Math.max(err.retryAfter, 0.5), 5) * 1000);
        continue;
      }
      if (askForKey(err)) {
        await new Promise((resolve) => $('api-key-use').addEventListener('click', resolve, { once: true }));
        $('error').textContent = '';
        continue;
      }
      const why = errorText(err);
      if (retryable(err) && failures < MODEL_BACKOFF_S.length) {
        const s = MODEL_BACKOFF_S[failures++];
        setStatus(`Loading the model: ${why} Trying again in ${s} s…`);
        await sleep(s * 1000);
        continue;
      }
      hook.failed = why;
      setStatus(`The editor could not start: ${why}`);
      $('error').textContent = `The editor could not start: ${why}`;
      await offerRetry();
      hook.failed = undefined;
      $('error').textContent = '';
      setStatus('Loading the model…');
      failures = 0;
    }
  }
}

async function start() {
  $('api-key').value = apiKey();
  $('api-key-group').addEventListener('submit', (e) => e.preventDefault());
  $('api-key-use').addEventListener('click', () => {
    setApiKey($('api-key').value.trim());
    if (app.current) show(app.current, false);
  });
  try {
    viewer = new Viewer($('view'), {
      onRender: () => {
        hook.renders++;
        hook.timings.render = viewer.renderMs;
        if (viewer.mesh && !hook.ready) {
          hook.ready = true;
          loadThumbnails(app.model);
        }
      },
    });
  } catch (err) {
    setStatus(`This browser cannot show the 3D view (WebGL): ${err.message}`);
    throw err;
  }
  $('front').addEventListener('click', () => viewer.front());
  $('profile').addEventListener('click', () => viewer.profile());
  $('reset-view').addEventListener('click', () => viewer.resetView());
  $('textured').addEventListener('change', () => viewer.setTextured($('textured').checked));
  document.addEventListener('keydown', onKey);
  $('view').addEventListener('keydown', onViewKey);
  // the skip link moves the focus without replacing the state in the address (#controls)
  document.querySelector('.skip').addEventListener('click', (e) => {
    e.preventDefault();
    $('controls').focus();
  });

  scheduler = new Scheduler({
    send,
    onResult,
    onError,
    onDrop,
    onBusy: (busy) => document.body.classList.toggle('busy', busy),
  });
  app.model = await loadModel();
  buildStatic(app.model);
  // a state in the address (a reload, or a link): restored, else the average head
  const linked = stateFromLocation();
  if (linked && !linked.error) {
    // on top of the average head, not sent: undo, or a refusal of the link's state
    // (rollBack), goes back to it
    app.history = [S.initialState()];
    app.index = 0;
    setStatus('Restoring the face from the link…');
    commit(linked);
  } else {
    setStatus('Synthesizing the average head…');
    commit(S.initialState());
    if (linked?.error) showError({ where: 'global' }, `${linked.error} Starting from the average head.`);
  }
  window.addEventListener('hashchange', onHashChange);

  hook.state = () => structuredClone(app.current);
  hook.history = () => ({ index: app.index, length: app.history.length });
  hook.provenance = () => structuredClone(app.shown?.provenance ?? null);
  hook.settled = () =>
    ((!!app.shown && !app.shown.draft && S.stateKey(app.shown.state) === S.stateKey(app.current)) || app.failedKey === S.stateKey(app.current)) &&
    scheduler.inFlight.size === 0 && !scheduler.pending && !scheduler.timer && !viewer.pending && app.held.length === 0 && !hashWriter.timer;
  hook.etag = () => app.shown?.res.etag ?? null;
}

start().catch((err) => {
  hook.failed = String(err?.message ?? err);
  setStatus(`The editor could not start: ${hook.failed}`);
  $('error').textContent = hook.failed;
});
