#!/usr/bin/env node
// Validates glTF / GLB files with the Khronos glTF-Validator (npm package `gltf-validator`,
// pinned in package.json; install it with `npm ci --prefix tools/gltf-validator`).
//
//   node tools/gltf-validator/validate.mjs FILE.glb [FILE.glb ...]
//
// For each file prints one summary line (errors, warnings, infos, hints), then every error
// and warning with its JSON pointer (or byte offset). Exits 1 if any file has an error or
// cannot be read or validated, 2 on bad usage, 0 otherwise (warnings are allowed).

import { readFile } from 'node:fs/promises';
import { basename } from 'node:path';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
const validator = require('gltf-validator');

const SEVERITY = ['error', 'warning', 'info', 'hint'];

async function validateFile(path) {
  const bytes = new Uint8Array(await readFile(path));
  const report = await validator.validateBytes(bytes, {
    uri: basename(path),
    maxIssues: 0, // unlimited: every error and warning is printed
    writeTimestamp: false,
  });
  const issues = report.issues;
  const counts =
    `${issues.numErrors} errors, ${issues.numWarnings} warnings, ` +
    `${issues.numInfos} infos, ${issues.numHints} hints`;
  const status = issues.numErrors > 0 ? 'FAIL' : 'ok';
  console.log(`${status} ${path}: ${counts}${issues.truncated ? ' (truncated)' : ''}`);
  for (const m of issues.messages) {
    if (m.severity > 1) continue;
    const where = m.pointer ?? (m.offset !== undefined ? `byte ${m.offset}` : '');
    console.log(`  ${SEVERITY[m.severity]} ${m.code}${where ? ` at ${where}` : ''}: ${m.message}`);
  }
  return issues.numErrors === 0;
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error(`usage: node tools/gltf-validator/validate.mjs FILE.glb [FILE.glb ...]`);
  console.error(`glTF-Validator ${validator.version()}`);
  process.exit(2);
}

let ok = true;
for (const file of files) {
  try {
    if (!(await validateFile(file))) ok = false;
  } catch (e) {
    console.log(`FAIL ${file}: ${e?.message ?? e}`);
    ok = false;
  }
}
process.exit(ok ? 0 : 1);
