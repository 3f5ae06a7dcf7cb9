// Unit tests of the unit formatting (node --test).
import assert from 'node:assert/strict';
import test from 'node:test';
import { unitSymbol, withUnit } from '../src/format.js';

test('units: the symbol after a number box, a value with its unit, spoken for screen readers', () => {
  assert.equal(unitSymbol('degrees'), '°');
  assert.equal(unitSymbol('mm'), 'mm');
  assert.equal(unitSymbol(undefined), '');
  assert.equal(withUnit('34.8', 'mm'), '34.8 mm');
  assert.equal(withUnit('120.0', 'degrees'), '120.0°');
  assert.equal(withUnit('120.0', 'degrees', { spoken: true }), '120.0 degrees');
  assert.equal(withUnit('34.8', 'mm', { spoken: true }), '34.8 mm');
  assert.equal(withUnit('0.415', undefined), '0.415');
  assert.equal(withUnit('?', ''), '?');
});
