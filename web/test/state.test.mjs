// Unit tests of the page state (node --test): the request each operation produces.
import assert from 'node:assert/strict';
import test from 'node:test';
import * as S from '../src/state.js';

const resolved = {
  eyes: { measurements: { biocular_width: 88 }, attributes: { eyes_wrinkles: 0.1 } },
  nose: { measurements: { nose_width: 33, nose_height: 56 }, attributes: { nose_shine: 0.4 } },
  mouth: { measurements: { mouth_width: 50 }, attributes: { mouth_lip_dark: 0.3 } },
  chin: { measurements: { chin_height: 25 }, attributes: { chin_skin_dark: 0.2 } },
};

test('a slider sets one measurement of a synthesize request', () => {
  const s = S.setMeasurement(S.initialState(), resolved, 'nose', 'nose_width', 36.5);
  assert.deepEqual(s, { kind: 'synthesize', request: { features: { nose: { measurements: { nose_width: 36.5 } } } } });
  assert.equal(S.endpoint(s), 'v1/synthesize');
  assert.deepEqual(S.toBody(s, { level: 1 }), { features: { nose: { measurements: { nose_width: 36.5 } } }, output: { level: 1 } });
});

test('operations do not mutate their input', () => {
  const a = S.setBase(S.initialState(), 'S012');
  const copy = structuredClone(a);
  S.setMeasurement(a, resolved, 'nose', 'nose_width', 30);
  S.importFeature(a, resolved, 'nose', { preset: 'nose-1' });
  assert.deepEqual(a, copy);
});

test('caricature 1 is the default and is dropped; base average is dropped', () => {
  let s = S.setCaricature(S.initialState(), resolved, 'mouth', 1.5);
  assert.deepEqual(s.request, { features: { mouth: { caricature: 1.5 } } });
  s = S.setCaricature(s, resolved, 'mouth', 1);
  assert.deepEqual(s.request, {});
  assert.deepEqual(S.setBase(S.setBase(s, 'S012'), 'average').request, {});
});

test('a preset import makes a transfer whose source is the synthesize request', () => {
  const s0 = S.setMeasurement(S.setBase(S.initialState(), 'S012'), resolved, 'nose', 'nose_width', 30);
  const s = S.importFeature(s0, resolved, 'nose', { preset: 'nose-3' }, { mode: 'exact' });
  assert.deepEqual(s, {
    kind: 'transfer',
    request: { source: { base: 'S012' }, features: [{ feature: 'nose', from: { preset: 'nose-3' }, shape: true, texture: true, mode: 'exact' }] },
  });
  assert.equal(S.endpoint(s), 'v1/transfer');
  assert.throws(() => S.importFeature(s, resolved, 'nose', { preset: 'nose-1' }, { shape: false, texture: false }));
});

// The service refuses a feature transferred twice (422 "nose is transferred twice").
const itemsPerFeature = (s) => {
  const n = {};
  for (const it of s.request.features ?? []) n[it.feature] = (n[it.feature] ?? 0) + 1;
  return n;
};
const transferred = { ...resolved, nose: { ...resolved.nose, shape: 'exact', texture: 'exact' } };

test('a second import of the same feature replaces the first: one item per feature', () => {
  const s = S.importFeature(S.setBase(S.initialState(), 'S012'), resolved, 'nose', { preset: 'nose-3' }, { mode: 'exact' });
  // both aspects again: the new item only
  const all = S.importFeature(s, transferred, 'nose', { example: 'S045' });
  assert.deepEqual(all.request, { source: { base: 'S012' }, features: [{ feature: 'nose', from: { example: 'S045' }, shape: true, texture: true, mode: 'measurements' }] });
  // the shape only, from elsewhere: the old texture becomes explicit attributes
  const t = S.importFeature(s, transferred, 'nose', { example: 'S045' }, { shape: true, texture: false });
  assert.deepEqual(t.request, {
    source: { base: 'S012', features: { nose: { texture: { nose_shine: 0.4 } } } },
    features: [{ feature: 'nose', from: { example: 'S045' }, shape: true, texture: false, mode: 'measurements' }],
  });
  // then the texture only, from a third place: the imported shape becomes measurements
  const u = S.importFeature(t, transferred, 'nose', { preset: 'nose-5' }, { shape: false, texture: true });
  assert.deepEqual(u.request, {
    source: { base: 'S012', features: { nose: { measurements: { nose_width: 33, nose_height: 56 } } } },
    features: [{ feature: 'nose', from: { preset: 'nose-5' }, shape: false, texture: true, mode: 'measurements' }],
  });
  assert.deepEqual(itemsPerFeature(u), { nose: 1 });
  // the other aspect from the same place and mode: the two join in one item, nothing baked
  const half = S.importFeature(S.initialState(), resolved, 'mouth', { preset: 'mouth-2' }, { shape: false, texture: true });
  const both = S.importFeature(half, S.missingResolved(), 'mouth', { preset: 'mouth-2' }, { shape: true, texture: false });
  assert.deepEqual(both.request, { features: [{ feature: 'mouth', from: { preset: 'mouth-2' }, shape: true, texture: true, mode: 'measurements' }] });
  // other features' items are kept
  const two = S.importFeature(S.importFeature(s, resolved, 'chin', { preset: 'chin-1' }), transferred, 'nose', { preset: 'nose-2' }, { texture: false });
  assert.deepEqual(itemsPerFeature(two), { nose: 1, chin: 1 });
});

test('an operation that needs the resolved values throws ResolvedMissing without them', () => {
  const none = S.missingResolved();
  const r = S.randomFace(S.initialState(), 7);
  assert.throws(() => S.randomFeature(r, none, 'nose', 9), S.ResolvedMissing);
  assert.throws(() => S.resetFeature(r, none, 'eyes'), S.ResolvedMissing);
  const tr = S.importFeature(S.initialState(), resolved, 'nose', { preset: 'nose-3' });
  assert.throws(() => S.setMeasurement(tr, none, 'nose', 'nose_width', 30), S.ResolvedMissing);
  assert.throws(() => S.importFeature(tr, none, 'nose', { preset: 'nose-4' }, { texture: false }), S.ResolvedMissing);
  // ... and the ones that do not need them still run
  assert.deepEqual(S.setMeasurement(r, none, 'nose', 'nose_width', 30).request.features, { nose: { measurements: { nose_width: 30 } } });
  assert.equal(S.setMeasurement(tr, none, 'mouth', 'mouth_width', 50).kind, 'transfer');
  assert.equal(S.importFeature(tr, none, 'nose', { preset: 'nose-4' }).request.features.length, 1);
});

test('editing a transferred shape bakes its measurements and keeps the texture transfer', () => {
  const s = S.importFeature(S.initialState(), resolved, 'nose', { preset: 'nose-3' });
  const t = S.setMeasurement(s, resolved, 'nose', 'nose_width', 40);
  assert.deepEqual(t.request, {
    source: { features: { nose: { measurements: { nose_width: 40, nose_height: 56 } } } },
    features: [{ feature: 'nose', from: { preset: 'nose-3' }, shape: false, texture: true, mode: 'measurements' }],
  });
  const u = S.setAttribute(t, resolved, 'nose', 'nose_shine', 0.9);
  assert.deepEqual(u, { kind: 'synthesize', request: { features: { nose: { measurements: { nose_width: 40, nose_height: 56 }, texture: { nose_shine: 0.9 } } } } });
});

test('random: whole face, one feature (the others keep their values), seed reuse, reset', () => {
  const r = S.randomFace(S.setBase(S.initialState(), 'S007'), 7);
  assert.deepEqual(r.request, { base: 'S007', random: { seed: 7 } });
  const n = S.randomFeature(r, resolved, 'nose', 9);
  assert.deepEqual(n.request.random, { seed: 9, features: ['nose'] });
  assert.deepEqual(Object.keys(n.request.features).sort(), ['chin', 'eyes', 'mouth']);
  assert.deepEqual(n.request.features.eyes, { measurements: { biocular_width: 88 }, texture: { eyes_wrinkles: 0.1 } });
  // a random feature whose texture is the base's keeps it: no attributes (they would make
  // the service re-synthesize the texture)
  const baseTex = Object.fromEntries(Object.entries(resolved).map(([f, v]) => [f, { ...v, shape: 'random', texture: 'base' }]));
  const m = S.randomFeature(r, baseTex, 'nose', 9);
  assert.deepEqual(m.request.features, { eyes: { measurements: { biocular_width: 88 } }, mouth: { measurements: { mouth_width: 50 } }, chin: { measurements: { chin_height: 25 } } });
  assert.deepEqual(S.resetFeature(r, baseTex, 'eyes').request.features.mouth, { measurements: { mouth_width: 50 } });
  assert.deepEqual(S.setSeed(n, 11).request.random, { seed: 11, features: ['nose'] });
  assert.deepEqual(S.setSeed(S.initialState(), 5).request, { random: { seed: 5 } });
  const reset = S.resetFeature(n, resolved, 'nose');
  assert.equal(reset.request.random, undefined);
  assert.equal(reset.request.features.nose, undefined);
  assert.deepEqual(S.resetAll(n).request, { base: 'S007' });
});

test('resetting one random feature of a random face bakes the other three', () => {
  const r = S.randomFace(S.initialState(), 3);
  const t = S.resetFeature(r, resolved, 'eyes');
  assert.equal(t.request.random, undefined);
  assert.deepEqual(Object.keys(t.request.features).sort(), ['chin', 'mouth', 'nose']);
});

test('restoring from provenance, the glTF JSON, or a bare request', () => {
  const prov = { kind: 'transfer', request: { source: { base: 'S012' }, features: [{ feature: 'nose', from: { preset: 'nose-1' } }], output: { level: 2 } }, resolved: {} };
  const want = { kind: 'transfer', request: { source: { base: 'S012' }, features: [{ feature: 'nose', from: { preset: 'nose-1' } }] } };
  assert.deepEqual(S.stateFromProvenance(JSON.stringify(prov)), want);
  assert.deepEqual(S.stateFromProvenance({ asset: { extras: { facesynth: prov } } }), want);
  assert.deepEqual(S.stateFromProvenance({ features: [{ feature: 'nose', from: { preset: 'nose-1' } }], source: { base: 'S012' } }), want);
  assert.deepEqual(S.stateFromProvenance('{"features":{"nose":{"caricature":2}},"output":{"level":1}}'), { kind: 'synthesize', request: { features: { nose: { caricature: 2 } } } });
  assert.throws(() => S.stateFromProvenance('[1]'));
  assert.throws(() => S.stateFromProvenance('{"kind":"other","request":{}}'));
  assert.throws(() => S.stateFromProvenance('not json'));
  // not a state: unknown members, wrong types
  assert.throws(() => S.stateFromProvenance('{"bogus":1}'), /unknown member "bogus"/);
  assert.throws(() => S.stateFromProvenance({ kind: 'synthesize', request: { features: [] } }), /features/);
  assert.throws(() => S.stateFromProvenance({ source: { output: {} }, features: [] }), /source\.output/);
  assert.throws(() => S.stateFromProvenance({ source: 3, features: [] }), /source/);
  assert.throws(() => S.stateFromProvenance('{"random":{"seed":18446744073709551615}}'), /larger than/);
  assert.deepEqual(S.stateFromProvenance('{"random":{"seed":9007199254740991}}').request, { random: { seed: 9007199254740991 } });
});

test('problem pointers land on their controls', () => {
  const syn = S.initialState();
  const tr = S.importFeature(syn, resolved, 'nose', { preset: 'nose-1' });
  assert.deepEqual(S.locatePointer(syn, '/features/nose/measurements/nose_width'), { where: 'measurement', feature: 'nose', id: 'nose_width' });
  assert.deepEqual(S.locatePointer(syn, '/features/mouth/normalized/mouth_width'), { where: 'measurement', feature: 'mouth', id: 'mouth_width' });
  assert.deepEqual(S.locatePointer(tr, '/source/features/eyes/texture/eyes_wrinkles'), { where: 'attribute', feature: 'eyes', id: 'eyes_wrinkles' });
  assert.deepEqual(S.locatePointer(tr, '/features/0/from/preset'), { where: 'transfer', item: 0 });
  assert.deepEqual(S.locatePointer(syn, '/features/chin/caricature'), { where: 'caricature', feature: 'chin' });
  assert.deepEqual(S.locatePointer(syn, '/random/seed'), { where: 'seed' });
  assert.deepEqual(S.locatePointer(syn, '/base'), { where: 'base' });
  assert.deepEqual(S.locatePointer(syn, ''), { where: 'global' });
});

test('canonical keys ignore key order', () => {
  assert.equal(S.canonical({ b: 1, a: { d: [1, { y: 2, x: 1 }], c: 'x' } }), S.canonical({ a: { c: 'x', d: [1, { x: 1, y: 2 }] }, b: 1 }));
  assert.notEqual(S.canonical({ a: [1, 2] }), S.canonical({ a: [2, 1] }));
});

test('the state in the URL fragment: round trip, average head empty, other fragments ignored, bad ones refused', () => {
  assert.equal(S.stateToHash(S.initialState()), '');
  let s = S.setMeasurement(S.setBase(S.initialState(), 'S012'), resolved, 'nose', 'nose_width', 36.123456789);
  s = S.importFeature(s, resolved, 'mouth', { preset: 'mouth-3' }, { shape: true, texture: false, mode: 'measurements' });
  s = S.setSeed(s, Number.MAX_SAFE_INTEGER);
  for (const state of [s, S.randomFace(S.initialState(), 7), S.setBase(S.initialState(), 'S001')]) {
    const h = S.stateToHash(state);
    assert.match(h, /^state=[A-Za-z0-9_-]+$/, 'URL-safe, no padding');
    const back = S.stateFromHash(`#${h}`);
    assert.deepEqual(back, state);
    assert.equal(S.stateKey(back), S.stateKey(state));
  }
  // keys in any order: the same state, the same fragment
  const a = S.stateToHash({ kind: 'synthesize', request: { random: { seed: 3 }, base: 'S002' } });
  assert.equal(a, S.stateToHash({ kind: 'synthesize', request: { base: 'S002', random: { seed: 3 } } }));
  assert.equal(S.stateFromHash(''), null);
  assert.equal(S.stateFromHash('#'), null);
  assert.equal(S.stateFromHash('#controls'), null);
  const enc = (text) => `#state=${Buffer.from(text).toString('base64url')}`;
  assert.throws(() => S.stateFromHash('#state=***'), /base64url/);
  assert.throws(() => S.stateFromHash('#state='), /base64url/);
  assert.throws(() => S.stateFromHash(enc('{not json')), /base64url-encoded JSON/);
  assert.throws(() => S.stateFromHash(enc('[1,2]')), /JSON object/);
  assert.throws(() => S.stateFromHash(enc('{"bogus":1}')), /bogus/);
  assert.throws(() => S.stateFromHash(enc('{"random":{"seed":18446744073709551615}}')), /seed/);
});

test('isExampleBase: an example id, not the average head', () => {
  assert.equal(S.isExampleBase('S012'), true);
  for (const b of ['average', '', undefined, null]) assert.equal(S.isExampleBase(b), false, String(b));
  assert.deepEqual(S.resetAll(S.setBase(S.initialState(), 'S012')).request, { base: 'S012' });
  assert.deepEqual(S.randomFace({ kind: 'synthesize', request: { base: 'average' } }, 1).request, { random: { seed: 1 } });
});
