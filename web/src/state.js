// The page state: the ONE request that produces the face, and the operations on it.
//
// A state is either
//   { kind: 'synthesize', request: SynthesizeRequest }                  (POST /v1/synthesize)
//   { kind: 'transfer',   request: { source?: SynthesizeRequest,        (POST /v1/transfer)
//                                    features: TransferItem[] } }
// always without `output` (added when sending: level 1 while dragging, level 2 after).
//
// Every operation is a pure function (state, resolved, ...) -> new state. `resolved` is
// `asset.extras.facesynth.resolved.features` of the face answered for THAT state (never
// another state's: main.js holds an operation until its state's face has arrived, see
// `missingResolved`): operations that would otherwise change what the user sees elsewhere
// "bake" it into explicit values (e.g. a transferred nose becomes its measurements when
// one of its sliders is moved; the other random features keep their values when one
// feature is re-drawn). Baked values keep the feature close, not identical: specified
// measurements go through the service's correction step, so a baked shape can move by a
// few millimetres.

/** Thrown by an operation that needs the resolved values when they are not known yet. */
export class ResolvedMissing extends Error {
  constructor() {
    super('the resolved values of the current face are not known yet');
    this.name = 'ResolvedMissing';
  }
}

/** A `resolved` to pass when the current state's face has not arrived: reading it throws
 * ResolvedMissing, so an operation that does not need it still runs. */
export function missingResolved() {
  const no = () => {
    throw new ResolvedMissing();
  };
  return new Proxy({}, { get: no, has: no, ownKeys: no, getOwnPropertyDescriptor: no });
}

export const FEATURES = ['eyes', 'nose', 'mouth', 'chin'];

export const initialState = () => ({ kind: 'synthesize', request: {} });

/** The base is an example (an id), not the average head ("average", or none given). */
export const isExampleBase = (base) => !!base && base !== 'average';

const clone = (x) => structuredClone(x);
const isEmpty = (o) => o == null || (typeof o === 'object' && Object.keys(o).length === 0);

/** The synthesize part of a state: the request itself, or a transfer's `source`. */
export function synthPart(state) {
  return state.kind === 'transfer' ? state.request.source ?? {} : state.request;
}

/** Mutable synthesize part of a cloned state. */
function synthOf(s) {
  if (s.kind === 'synthesize') return s.request;
  s.request.source ??= {};
  return s.request.source;
}

function featureOf(sp, f) {
  sp.features ??= {};
  return (sp.features[f] ??= {});
}

/** Drops empty members; a transfer with no items left becomes a plain synthesize. */
function tidy(s) {
  const sp = synthOf(s);
  if (sp.features) {
    for (const f of Object.keys(sp.features)) {
      const fe = sp.features[f];
      for (const k of ['measurements', 'normalized', 'texture']) if (isEmpty(fe[k])) delete fe[k];
      if (isEmpty(fe)) delete sp.features[f];
    }
    if (isEmpty(sp.features)) delete sp.features;
  }
  if (s.kind === 'transfer') {
    s.request.features = (s.request.features ?? []).filter((it) => it.shape !== false || it.texture !== false);
    if (s.request.features.length === 0) return { kind: 'synthesize', request: s.request.source ?? {} };
    if (isEmpty(s.request.source)) delete s.request.source;
  }
  return s;
}

/** The features drawn at random by the request (in FEATURES order). */
export function randomFeatures(sp) {
  if (!sp.random) return [];
  return sp.random.features ? FEATURES.filter((f) => sp.random.features.includes(f)) : [...FEATURES];
}

/** Writes the feature's current shape (all measurements, as resolved) into the request. */
function bakeShape(sp, f, resolved) {
  const r = resolved?.[f];
  if (!r?.measurements) return;
  const fe = featureOf(sp, f);
  const norm = fe.normalized ?? {};
  const baked = {};
  for (const [id, v] of Object.entries(r.measurements)) if (!(id in norm)) baked[id] = v;
  fe.measurements = { ...baked, ...(fe.measurements ?? {}) };
}

/** Writes the feature's current texture attributes (as resolved) into the request. A
 * texture that is the base's own ("base") is left alone: giving its attributes would make
 * the service re-synthesize it, which changes its look. */
function bakeTexture(sp, f, resolved) {
  const r = resolved?.[f];
  if (!r?.attributes || r.texture === 'base') return;
  const fe = featureOf(sp, f);
  fe.texture = { ...r.attributes, ...(fe.texture ?? {}) };
}

/** A transferred aspect ('shape' | 'texture') of feature f becomes explicit source values. */
function detach(s, sp, f, aspect, resolved) {
  if (s.kind !== 'transfer') return;
  for (const it of s.request.features) {
    if (it.feature !== f || it[aspect] === false) continue;
    if (aspect === 'shape') bakeShape(sp, f, resolved);
    else bakeTexture(sp, f, resolved);
    it[aspect] = false;
  }
}

/** Changes the random draw to `draw` with `seed`; features that were random and are not
 * re-drawn (or `drop`ped) keep their values (their shape measurements are baked, and
 * their texture attributes when the texture is not the base's). */
function redraw(sp, resolved, draw, seed, drop = []) {
  const before = randomFeatures(sp);
  for (const f of before) {
    if (draw.includes(f) || drop.includes(f)) continue;
    bakeShape(sp, f, resolved);
    bakeTexture(sp, f, resolved);
  }
  if (draw.length === 0) delete sp.random;
  else if (draw.length === FEATURES.length) sp.random = { seed };
  else sp.random = { seed, features: FEATURES.filter((f) => draw.includes(f)) };
}

export function setMeasurement(state, resolved, f, id, value) {
  const s = clone(state);
  const sp = synthOf(s);
  detach(s, sp, f, 'shape', resolved);
  const fe = featureOf(sp, f);
  if (fe.normalized) delete fe.normalized[id];
  (fe.measurements ??= {})[id] = value;
  return tidy(s);
}

export function setAttribute(state, resolved, f, id, value) {
  const s = clone(state);
  const sp = synthOf(s);
  detach(s, sp, f, 'texture', resolved);
  (featureOf(sp, f).texture ??= {})[id] = value;
  return tidy(s);
}

export function setCaricature(state, resolved, f, value) {
  const s = clone(state);
  const sp = synthOf(s);
  detach(s, sp, f, 'shape', resolved);
  const fe = featureOf(sp, f);
  if (value === 1) delete fe.caricature;
  else fe.caricature = value;
  return tidy(s);
}

export function setBase(state, base) {
  const s = clone(state);
  const sp = synthOf(s);
  if (isExampleBase(base)) sp.base = base;
  else delete sp.base;
  return tidy(s);
}

/** The feature back to the base's own: no values, no transfer, not random. */
export function resetFeature(state, resolved, f) {
  let s = clone(state);
  const sp = synthOf(s);
  if (sp.features) delete sp.features[f];
  if (sp.random) {
    const rest = randomFeatures(sp).filter((g) => g !== f);
    if (rest.length !== randomFeatures(sp).length) redraw(sp, resolved, [], 0, [f]);
  }
  if (s.kind === 'transfer') s.request.features = s.request.features.filter((it) => it.feature !== f);
  return tidy(s);
}

/** Everything back to the base (the base itself is kept). */
export function resetAll(state) {
  const base = synthPart(state).base;
  return { kind: 'synthesize', request: isExampleBase(base) ? { base } : {} };
}

/** A whole random face on the current base. */
export function randomFace(state, seed) {
  const base = synthPart(state).base;
  const request = { random: { seed } };
  if (isExampleBase(base)) request.base = base;
  return { kind: 'synthesize', request };
}

/** A new random draw of feature f only (the other features keep their values). */
export function randomFeature(state, resolved, f, seed) {
  const s = clone(state);
  const sp = synthOf(s);
  redraw(sp, resolved, [f], seed);
  if (sp.features) delete sp.features[f];
  if (s.kind === 'transfer') s.request.features = s.request.features.filter((it) => it.feature !== f);
  return tidy(s);
}

/** Reuses a seed: the features drawn at random now (all four when none) with this seed. */
export function setSeed(state, seed) {
  const s = clone(state);
  const sp = synthOf(s);
  const draw = randomFeatures(sp);
  sp.random = draw.length === 0 || draw.length === FEATURES.length ? { seed } : { seed, features: draw };
  return tidy(s);
}

const sameFrom = (a, b) => a.preset === b.preset && a.example === b.example;

/** Imports feature f from `{preset}` or `{example}`: a transfer item (shape and/or texture,
 * mode 'measurements' | 'exact'), replacing what the feature had for those aspects. The
 * request keeps at most one item per feature (the service refuses a feature transferred
 * twice): an aspect of an earlier import that is not re-imported either joins the new
 * item (same `from` and `mode`) or becomes explicit values, baked from `resolved`. */
export function importFeature(state, resolved, f, from, { shape = true, texture = true, mode = 'measurements' } = {}) {
  if (!shape && !texture) throw new Error('choose shape, texture or both');
  const s = clone(state);
  const t = s.kind === 'transfer' ? s : { kind: 'transfer', request: { source: s.request, features: [] } };
  const sp = synthOf(t);
  const item = { feature: f, from: { ...from }, shape, texture, mode };
  for (const it of t.request.features) {
    if (it.feature !== f) continue;
    const keepShape = !shape && it.shape !== false;
    const keepTexture = !texture && it.texture !== false;
    if (sameFrom(it.from ?? {}, from) && (it.mode ?? 'measurements') === mode) {
      if (keepShape) item.shape = true;
      if (keepTexture) item.texture = true;
    } else {
      if (keepShape) bakeShape(sp, f, resolved);
      if (keepTexture) bakeTexture(sp, f, resolved);
    }
  }
  const fe = sp.features?.[f];
  if (fe) {
    if (item.shape) for (const k of ['measurements', 'normalized', 'caricature']) delete fe[k];
    if (item.texture) delete fe.texture;
  }
  t.request.features = t.request.features.filter((it) => it.feature !== f);
  t.request.features.push(item);
  return tidy(t);
}

/** A state from pasted text: `asset.extras.facesynth` (with `.request` and `.kind`), the
 * whole glTF JSON, or a bare synthesize or transfer request. Throws Error on nonsense. */
export function stateFromProvenance(value) {
  if (typeof value === 'string') {
    // Seeds are unsigned 64-bit; a JavaScript number holds integers exactly only to 2^53.
    for (const m of value.matchAll(/"seed"\s*:\s*(\d+)/g)) {
      if (!Number.isSafeInteger(Number(m[1]))) throw new Error(`seed ${m[1]} is larger than this page can keep exactly (${Number.MAX_SAFE_INTEGER})`);
    }
  }
  let v = typeof value === 'string' ? JSON.parse(value) : value;
  if (v?.asset?.extras?.facesynth) v = v.asset.extras.facesynth;
  if (!v || typeof v !== 'object' || Array.isArray(v)) throw new Error('expected a JSON object');
  let kind;
  let request;
  if (v.request && typeof v.request === 'object') {
    kind = v.kind ?? (isTransferRequest(v.request) ? 'transfer' : 'synthesize');
    request = clone(v.request);
  } else {
    kind = isTransferRequest(v) ? 'transfer' : 'synthesize';
    request = clone(v);
  }
  if (kind !== 'synthesize' && kind !== 'transfer') throw new Error(`unknown kind "${kind}"`);
  delete request.output;
  checkShape(kind, request);
  if (kind === 'transfer' && request.source !== undefined) checkShape('synthesize', request.source, 'source.');
  return { kind, request };
}

const MEMBERS = { synthesize: ['base', 'features', 'random'], transfer: ['source', 'features'] };
const isObject = (x) => !!x && typeof x === 'object' && !Array.isArray(x);

/** The outline of a request (its members and their JSON types); the service checks the rest. */
function checkShape(kind, r, at = '') {
  if (!isObject(r)) throw new Error(`${at ? at.slice(0, -1) : 'the request'} is not a JSON object`);
  const unknown = Object.keys(r).filter((k) => !MEMBERS[kind].includes(k) && !(at === '' && k === 'output'));
  if (unknown.length) throw new Error(`unknown member ${unknown.map((k) => `"${at}${k}"`).join(', ')} (a ${kind} request has ${MEMBERS[kind].join(', ')})`);
  if (kind === 'transfer') {
    if (!Array.isArray(r.features)) throw new Error('a transfer request needs a features array');
    if (r.source !== undefined && !isObject(r.source)) throw new Error('"source" is not a JSON object');
    return;
  }
  if (r.features !== undefined && !isObject(r.features)) throw new Error(`"${at}features" is not a JSON object`);
  if (r.random !== undefined && !isObject(r.random)) throw new Error(`"${at}random" is not a JSON object`);
  if (r.base !== undefined && typeof r.base !== 'string') throw new Error(`"${at}base" is not a string`);
}

function isTransferRequest(r) {
  return 'source' in r || Array.isArray(r.features);
}

// ---------------------------------------------------------------- the state in the URL

/** The fragment (without '#') that holds a state: `state=` and the base64url of the
 * request's canonical JSON; '' for the average head (nothing to keep). */
export const HASH_PREFIX = 'state=';

export function stateToHash(state) {
  if (state.kind === 'synthesize' && isEmpty(state.request)) return '';
  return `${HASH_PREFIX}${toBase64url(canonical(state.request))}`;
}

/** The state a fragment holds (read like pasted provenance: stateFromProvenance), or null
 * when it holds none (empty, or another fragment such as `#controls`). Throws Error when
 * it claims a state that is not one. */
export function stateFromHash(hash) {
  const h = String(hash ?? '').replace(/^#/, '');
  if (!h.startsWith(HASH_PREFIX)) return null;
  let text;
  try {
    text = fromBase64url(h.slice(HASH_PREFIX.length));
  } catch {
    throw new Error('it is not base64url-encoded JSON');
  }
  let value;
  try {
    value = JSON.parse(text);
  } catch {
    throw new Error('it is not base64url-encoded JSON');
  }
  if (!isObject(value)) throw new Error('expected a JSON object');
  return stateFromProvenance(text);
}

function toBase64url(text) {
  let bin = '';
  for (const b of new TextEncoder().encode(text)) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, '-').replace(/\//g, '_').replace(/=+$/, '');
}

function fromBase64url(b64) {
  if (!/^[A-Za-z0-9_-]+$/.test(b64) || b64.length % 4 === 1) throw new Error('not base64url');
  const bin = atob(b64.replace(/-/g, '+').replace(/_/g, '/') + '='.repeat((4 - (b64.length % 4)) % 4));
  return new TextDecoder('utf-8', { fatal: true }).decode(Uint8Array.from(bin, (c) => c.charCodeAt(0)));
}

/** The body to POST. */
export function toBody(state, output) {
  return output ? { ...state.request, output } : { ...state.request };
}

export const endpoint = (state) => (state.kind === 'transfer' ? 'v1/transfer' : 'v1/synthesize');

/** A canonical string of any JSON value (object keys sorted): equal requests, equal keys. */
export function canonical(v) {
  if (Array.isArray(v)) return `[${v.map(canonical).join(',')}]`;
  if (v && typeof v === 'object') {
    return `{${Object.keys(v).sort().map((k) => `${JSON.stringify(k)}:${canonical(v[k])}`).join(',')}}`;
  }
  return JSON.stringify(v);
}

export const stateKey = (state) => `${state.kind} ${canonical(state.request)}`;

/** The value of measurement `id` the user set in the state (real units), or undefined. */
export function specifiedMeasurement(state, f, m) {
  const fe = synthPart(state).features?.[f];
  if (!fe) return undefined;
  if (fe.measurements && m.id in fe.measurements) return fe.measurements[m.id];
  if (fe.normalized && m.id in fe.normalized) return fe.normalized[m.id] * m.maximum;
  return undefined;
}

export function specifiedAttribute(state, f, id) {
  return synthPart(state).features?.[f]?.texture?.[id];
}

export function specifiedCaricature(state, f) {
  return synthPart(state).features?.[f]?.caricature;
}

/** Where a problem's JSON pointer lands: { feature, control } or { transferItem } etc. */
export function locatePointer(state, pointer) {
  if (typeof pointer !== 'string' || pointer === '') return { where: 'global' };
  let parts = pointer.split('/').slice(1).map((p) => p.replace(/~1/g, '/').replace(/~0/g, '~'));
  if (state.kind === 'transfer') {
    if (parts[0] === 'source') parts = parts.slice(1);
    else if (parts[0] === 'features') return { where: 'transfer', item: Number(parts[1]) };
    else return { where: 'global' };
  }
  if (parts[0] === 'base') return { where: 'base' };
  if (parts[0] === 'random') return { where: 'seed' };
  if (parts[0] === 'features' && FEATURES.includes(parts[1])) {
    const f = parts[1];
    if ((parts[2] === 'measurements' || parts[2] === 'normalized') && parts[3]) return { where: 'measurement', feature: f, id: parts[3] };
    if (parts[2] === 'texture' && parts[3]) return { where: 'attribute', feature: f, id: parts[3] };
    if (parts[2] === 'caricature') return { where: 'caricature', feature: f };
    return { where: 'feature', feature: f };
  }
  return { where: 'global' };
}
