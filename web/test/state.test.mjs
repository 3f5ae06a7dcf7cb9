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
  S.importFeature(a, 'nose', { preset: 'nose-1' });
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
  const s = S.importFeature(s0, 'nose', { preset: 'nose-3' }, { mode: 'exact' });
  assert.deepEqual(s, {
    kind: 'transfer',
    request: { source: { base: 'S012' }, features: [{ feature: 'nose', from: { preset: 'nose-3' }, shape: true, texture: true, mode: 'exact' }] },
  });
  assert.equal(S.endpoint(s), 'v1/transfer');
  // a second import of the same feature replaces the first
  const t = S.importFeature(s, 'nose', { example: 'S045' }, { shape: true, texture: false });
  assert.deepEqual(t.request.features, [
    { feature: 'nose', from: { preset: 'nose-3' }, shape: false, texture: true, mode: 'exact' },
    { feature: 'nose', from: { example: 'S045' }, shape: true, texture: false, mode: 'measurements' },
  ]);
  assert.throws(() => S.importFeature(s, 'nose', { preset: 'nose-1' }, { shape: false, texture: false }));
});

test('editing a transferred shape bakes its measurements and keeps the texture transfer', () => {
  const s = S.importFeature(S.initialState(), 'nose', { preset: 'nose-3' });
  const t = S.setMeasurement(s, resolved, 'nose', 'nose_width', 40);
  assert.deepEqual(t.request, {
    source: { features: { nose: { measurements: { nose_width: 40, nose_height: 56 } } } },
    features: [{ feature: 'nose', from: { preset: 'nose-3' }, shape: false, texture: true, mode: 'measurements' }],
  });
  const u = S.setAttribute(t, resolved, 'nose', 'nose_shine', 0.9);
  assert.deepEqual(u, { kind: 'synthesize', request: { features: { nose: { measurements: { nose_width: 40, nose_height: 56 }, texture: { nose_shine: 0.9 } } } } });
});

test('random: whole face, one feature (the others keep their look), seed reuse, reset', () => {
  const r = S.randomFace(S.setBase(S.initialState(), 'S007'), 7);
  assert.deepEqual(r.request, { base: 'S007', random: { seed: 7 } });
  const n = S.randomFeature(r, resolved, 'nose', 9);
  assert.deepEqual(n.request.random, { seed: 9, features: ['nose'] });
  assert.deepEqual(Object.keys(n.request.features).sort(), ['chin', 'eyes', 'mouth']);
  assert.deepEqual(n.request.features.eyes, { measurements: { biocular_width: 88 }, texture: { eyes_wrinkles: 0.1 } });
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
  assert.throws(() => S.stateFromProvenance('{"random":{"seed":18446744073709551615}}'), /larger than/);
  assert.deepEqual(S.stateFromProvenance('{"random":{"seed":9007199254740991}}').request, { random: { seed: 9007199254740991 } });
});

test('problem pointers land on their controls', () => {
  const syn = S.initialState();
  const tr = S.importFeature(syn, 'nose', { preset: 'nose-1' });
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
