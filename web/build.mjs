#!/usr/bin/env node
// Builds the page into dist/: index.html plus assets/main-<hash>.js and .css (content
// hashes, relative URLs only). Deterministic: the same sources and lock give the same bytes.
//
//   npm run build            (or: node build.mjs)

import { build } from 'esbuild';
import { mkdir, readFile, rm, writeFile } from 'node:fs/promises';
import { dirname, join, relative } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const dist = join(here, 'dist');

await rm(dist, { recursive: true, force: true });
await mkdir(join(dist, 'assets'), { recursive: true });

const result = await build({
  absWorkingDir: here,
  entryPoints: ['src/main.js'],
  outdir: 'dist/assets',
  entryNames: '[name]-[hash]',
  assetNames: '[name]-[hash]',
  bundle: true,
  format: 'esm',
  target: ['es2022', 'chrome100', 'firefox100', 'safari16'],
  minify: true,
  legalComments: 'eof',
  charset: 'utf8',
  metafile: true,
  logLevel: 'warning',
});

let js;
let css;
for (const [out, info] of Object.entries(result.metafile.outputs)) {
  if (info.entryPoint === 'src/main.js') {
    js = out;
    css = info.cssBundle;
  }
}
if (!js || !css) throw new Error('esbuild produced no JS or CSS bundle');
const rel = (p) => relative('dist', p).split('\\').join('/');

const html = (await readFile(join(here, 'src/index.html'), 'utf8')).replace('%JS%', rel(js)).replace('%CSS%', rel(css));
await writeFile(join(dist, 'index.html'), html);

for (const out of Object.keys(result.metafile.outputs)) console.log(`  ${out}  ${result.metafile.outputs[out].bytes} bytes`);
console.log('  dist/index.html');
