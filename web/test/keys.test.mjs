// Unit tests of the keyboard shortcuts (node --test): which element takes which key.
import assert from 'node:assert/strict';
import test from 'node:test';
import { isTyping, orbitStepOf, shortcutOf, singleKeysAllowed } from '../src/keys.js';

const node = (tagName, more = {}) => ({ tagName: tagName.toUpperCase(), ...more });
const body = node('body');
const canvas = node('canvas');
const slider = node('input', { type: 'range' });
const checkbox = node('input', { type: 'checkbox' });
const number = node('input', { type: 'number' });
const key = (k, target, mods = {}) => ({ key: k, target, ...mods });

test('F, P, R and T act on the view and on the body only, never on a form control (WCAG 2.1.4)', () => {
  for (const t of [body, canvas, node('html'), node('pre'), node('section'), null]) {
    assert.equal(shortcutOf(key('f', t)), 'front', tagOfName(t));
    assert.equal(shortcutOf(key('p', t)), 'profile');
    assert.equal(shortcutOf(key('R', t)), 'reset-view');
    assert.equal(shortcutOf(key('t', t)), 'textured');
  }
  for (const t of [slider, checkbox, number, node('select'), node('textarea'), node('button'), node('summary'), node('a'), node('div', { isContentEditable: true })]) {
    for (const k of ['f', 'p', 'r', 't']) assert.equal(shortcutOf(key(k, t)), null, `${k} on ${tagOfName(t)}`);
    assert.equal(singleKeysAllowed(t), false);
  }
  assert.equal(shortcutOf(key('f', canvas, { shiftKey: true })), null);
  assert.equal(shortcutOf(key('f', canvas, { altKey: true })), null);
  assert.equal(shortcutOf(key('x', canvas)), null);
});

test('Ctrl+Z / Ctrl+Shift+Z / Ctrl+Y undo and redo, also on a slider, but not in a text field', () => {
  for (const t of [body, canvas, slider, checkbox, node('button')]) {
    assert.equal(shortcutOf(key('z', t, { ctrlKey: true })), 'undo');
    assert.equal(shortcutOf(key('Z', t, { ctrlKey: true, shiftKey: true })), 'redo');
    assert.equal(shortcutOf(key('y', t, { metaKey: true })), 'redo');
  }
  for (const t of [number, node('input'), node('textarea'), node('select')]) {
    assert.ok(isTyping(t));
    assert.equal(shortcutOf(key('z', t, { ctrlKey: true })), null);
  }
  assert.equal(shortcutOf(key('z', body, { ctrlKey: true, altKey: true })), null);
});

test('arrow keys orbit (Shift: larger steps); with Ctrl, Alt or Meta they are left alone', () => {
  const [az, polar] = orbitStepOf({ key: 'ArrowLeft' });
  assert.ok(az > 0 && polar === 0);
  assert.deepEqual(orbitStepOf({ key: 'ArrowRight' }), [-az, 0]);
  assert.deepEqual(orbitStepOf({ key: 'ArrowUp' }), [0, az]);
  assert.deepEqual(orbitStepOf({ key: 'ArrowDown' }), [0, -az]);
  assert.ok(orbitStepOf({ key: 'ArrowLeft', shiftKey: true })[0] > az);
  assert.equal(orbitStepOf({ key: 'ArrowLeft', ctrlKey: true }), null);
  assert.equal(orbitStepOf({ key: 'f' }), null);
});

function tagOfName(t) {
  return t ? t.tagName.toLowerCase() : 'null';
}
