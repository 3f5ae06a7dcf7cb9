#!/usr/bin/env node
// End-to-end test of the web page (issue 6 checks) in headless Chromium (Debian's
// /usr/bin/chromium) driven by playwright-core. The service must already be running:
//
//   node web/e2e/e2e.mjs --url http://127.0.0.1:8099 [--screenshot docs/ui.png]
//                        [--chromium /usr/bin/chromium] [--keep-going]
//
// Checks: the page loads with the average head rendered; every control is labelled;
// moving the nose-width slider fires a request and changes the canvas; undo restores the
// previous parameters and image (redo too); an out-of-range value is shown next to its
// control and not committed, and the next edit elsewhere works; a state the service
// refuses (page.route) leaves the history; a slow answer shows "Synthesizing…", and an
// operation that bakes waits for the face (Random nose right after Random face); a
// preset import changes the nose; the download yields a valid .glb (tools/gltf-validator
// when installed); restoring pasted provenance reproduces the face, and a non-state is
// refused; a second, partial import of the same feature is accepted; the view turns
// (profile key, orbit drag) and comes back (reset view). At 360×740 the slider rows stack
// and the view stays in sight; a reload restores the state from the address (same
// request, same ETag), a bad link is refused; a failed GET v1/model is retried (and
// Retry offered), an HTML 502 says "Service error (502)"; the import mode defaults to
// measurements; F/P/R/T do nothing on a slider, and the arrow keys orbit the view.
// Saves a screenshot (default docs/ui.png, relative to the repository root).
// Exits 0 when all pass, 1 on a failed check, 2 on bad usage.

import { spawnSync } from 'node:child_process';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { inflateSync } from 'node:zlib';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const repo = resolve(here, '..', '..');

// ---------------------------------------------------------------- arguments

function parseArgs(argv) {
  const out = { url: null, screenshot: 'docs/ui.png', chromium: process.env.CHROMIUM || '/usr/bin/chromium', keepGoing: false, timeout: 30_000 };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) usage(`${a} needs a value`);
      return argv[++i];
    };
    if (a === '--url') out.url = value();
    else if (a === '--screenshot') out.screenshot = value();
    else if (a === '--chromium') out.chromium = value();
    else if (a === '--timeout-ms') out.timeout = Number(value());
    else if (a === '--keep-going') out.keepGoing = true;
    else if (a === '-h' || a === '--help') usage();
    else usage(`unknown argument ${a}`);
  }
  if (!out.url) usage('--url is required');
  return out;
}

function usage(problem) {
  if (problem) console.error(`e2e: ${problem}`);
  console.error('usage: node web/e2e/e2e.mjs --url http://127.0.0.1:PORT [--screenshot docs/ui.png] [--chromium /usr/bin/chromium] [--keep-going]');
  process.exit(2);
}

const args = parseArgs(process.argv.slice(2));
const base = args.url.endsWith('/') ? args.url : `${args.url}/`;
const screenshotPath = resolve(repo, args.screenshot);

// ---------------------------------------------------------------- PNG pixels

/** Decodes an 8-bit, non-interlaced PNG (what Chromium's screenshots are) to RGBA. */
function decodePng(buf) {
  if (buf.readUInt32BE(0) !== 0x89504e47) throw new Error('not a PNG');
  let pos = 8;
  let width = 0;
  let height = 0;
  let colorType = 0;
  const idat = [];
  while (pos < buf.length) {
    const len = buf.readUInt32BE(pos);
    const type = buf.toString('latin1', pos + 4, pos + 8);
    const data = buf.subarray(pos + 8, pos + 8 + len);
    if (type === 'IHDR') {
      width = data.readUInt32BE(0);
      height = data.readUInt32BE(4);
      if (data[8] !== 8 || data[12] !== 0) throw new Error('unsupported PNG (bit depth or interlace)');
      colorType = data[9];
    } else if (type === 'IDAT') idat.push(data);
    else if (type === 'IEND') break;
    pos += 12 + len;
  }
  const channels = { 2: 3, 6: 4, 0: 1, 4: 2 }[colorType];
  if (!channels) throw new Error(`unsupported PNG colour type ${colorType}`);
  const raw = inflateSync(Buffer.concat(idat));
  const stride = width * channels;
  const px = Buffer.alloc(stride * height);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)];
    const line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; x++) {
      const a = x >= channels ? px[y * stride + x - channels] : 0;
      const b = y > 0 ? px[(y - 1) * stride + x] : 0;
      const c = x >= channels && y > 0 ? px[(y - 1) * stride + x - channels] : 0;
      let v = line[x];
      if (filter === 1) v += a;
      else if (filter === 2) v += b;
      else if (filter === 3) v += (a + b) >> 1;
      else if (filter === 4) {
        const p = a + b - c;
        const pa = Math.abs(p - a);
        const pb = Math.abs(p - b);
        const pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      px[y * stride + x] = v & 0xff;
    }
  }
  const rgba = Buffer.alloc(width * height * 4);
  for (let i = 0; i < width * height; i++) {
    const s = i * channels;
    if (channels >= 3) {
      rgba[i * 4] = px[s];
      rgba[i * 4 + 1] = px[s + 1];
      rgba[i * 4 + 2] = px[s + 2];
    } else rgba[i * 4] = rgba[i * 4 + 1] = rgba[i * 4 + 2] = px[s];
    rgba[i * 4 + 3] = channels === 4 ? px[s + 3] : channels === 2 ? px[s + 1] : 255;
  }
  return { width, height, rgba };
}

const luminance = (img, i) => 0.299 * img.rgba[i * 4] + 0.587 * img.rgba[i * 4 + 1] + 0.114 * img.rgba[i * 4 + 2];

function stats(img) {
  let sum = 0;
  let sq = 0;
  const n = img.width * img.height;
  for (let i = 0; i < n; i++) {
    const l = luminance(img, i);
    sum += l;
    sq += l * l;
  }
  const mean = sum / n;
  return { mean, sd: Math.sqrt(Math.max(0, sq / n - mean * mean)) };
}

/** Mean absolute RGB difference (0–255), the share of pixels that differ by more than 8,
 * and the centre of those pixels (fractions of width and height). */
function diff(a, b) {
  if (a.width !== b.width || a.height !== b.height) throw new Error(`canvas size changed: ${a.width}×${a.height} → ${b.width}×${b.height}`);
  let total = 0;
  let changed = 0;
  let cx = 0;
  let cy = 0;
  for (let y = 0; y < a.height; y++) {
    for (let x = 0; x < a.width; x++) {
      const i = (y * a.width + x) * 4;
      const d = (Math.abs(a.rgba[i] - b.rgba[i]) + Math.abs(a.rgba[i + 1] - b.rgba[i + 1]) + Math.abs(a.rgba[i + 2] - b.rgba[i + 2])) / 3;
      total += d;
      if (d > 8) {
        changed++;
        cx += x;
        cy += y;
      }
    }
  }
  const n = a.width * a.height;
  return { mean: total / n, changed: changed / n, cx: changed ? cx / changed / a.width : NaN, cy: changed ? cy / changed / a.height : NaN };
}

/** JSON with sorted keys: equal requests, equal strings. */
const canonical = (v) =>
  Array.isArray(v) ? `[${v.map(canonical).join(',')}]` : v && typeof v === 'object' ? `{${Object.keys(v).sort().map((k) => `${JSON.stringify(k)}:${canonical(v[k])}`).join(',')}}` : JSON.stringify(v);

const fmt = (d) => `mean |Δ| ${d.mean.toFixed(3)}, ${(d.changed * 100).toFixed(2)}% of pixels changed`;

// ---------------------------------------------------------------- checks

const results = [];
let failed = 0;

async function check(name, fn) {
  const t0 = Date.now();
  try {
    const note = await fn();
    results.push({ name, ok: true });
    console.log(`ok   ${name}${note ? ` — ${note}` : ''} (${Date.now() - t0} ms)`);
  } catch (err) {
    failed++;
    results.push({ name, ok: false });
    console.log(`FAIL ${name}: ${String(err?.message ?? err).replace(/\x1b\[[0-9;]*m/g, '')}`);
    if (!args.keepGoing) throw new Stop();
  }
}
class Stop extends Error {}

function assert(cond, message) {
  if (!cond) throw new Error(message);
}

if (!existsSync(args.chromium)) {
  console.error(`e2e: no Chromium at ${args.chromium} (apt-get install -y chromium, or pass --chromium PATH)`);
  process.exit(1);
}

const userDataDir = mkdtempSync(join(tmpdir(), 'facesynth-e2e-'));
const downloads = mkdtempSync(join(tmpdir(), 'facesynth-e2e-dl-'));
let context;
let exitCode = 0;
try {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: args.chromium,
    headless: true,
    chromiumSandbox: false,
    acceptDownloads: true,
    viewport: { width: 1400, height: 900 },
    args: [
      '--headless',
      '--no-sandbox',
      '--disable-gpu',
      '--disable-quic',
      '--no-first-run',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      // WebGL without a GPU: SwiftShader through ANGLE.
      '--use-angle=swiftshader',
      '--enable-unsafe-swiftshader',
    ],
  });
  context.setDefaultTimeout(args.timeout);
  const page = context.pages()[0] ?? (await context.newPage());
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  page.on('console', (m) => {
    if (m.type() === 'error') pageErrors.push(`console: ${m.text()}`);
  });
  const faceRequests = [];
  page.on('request', (r) => {
    const u = new URL(r.url());
    if (r.method() === 'POST' && /\/v1\/(synthesize|transfer)$/.test(u.pathname)) {
      let body = null;
      try {
        body = JSON.parse(r.postData() ?? 'null');
      } catch {
        /* not JSON */
      }
      faceRequests.push({ path: u.pathname, body, thumbnail: /^thumb-/.test(r.headers()['x-request-id'] ?? '') });
    }
  });
  // Face requests made by the editor (the preset thumbnails' aside: X-Request-Id thumb-*).
  const editorRequests = () => faceRequests.filter((r) => !r.thumbnail);

  const settle = async () => {
    await page.waitForFunction(() => window.__facesynth?.settled?.() === true);
    // two frames: the last render is on screen
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
  };
  const canvasShot = async () => decodePng(await page.locator('#view').screenshot());
  const state = () => page.evaluate(() => window.__facesynth.state());
  const noseWidth = (s) => (s.kind === 'transfer' ? s.request.source : s.request)?.features?.nose?.measurements?.nose_width;

  let first;
  await check('the page loads with the average head rendered', async () => {
    const res = await page.goto(base, { waitUntil: 'load' });
    assert(res && res.ok(), `GET ${base} answered ${res?.status()}`);
    const isEditor = await page
      .waitForFunction(() => window.__facesynth !== undefined, null, { timeout: 10_000 })
      .then(() => true, () => false);
    const title = await page.title();
    assert(isEditor, `${base} is not the facesynth editor (title "${title}", no window.__facesynth): does the service serve web/dist at / (run npm ci && npm run build in web/ first)?`);
    await page.waitForFunction(() => window.__facesynth?.ready === true || window.__facesynth?.failed, null, { timeout: args.timeout * 2 });
    const failedMsg = await page.evaluate(() => window.__facesynth.failed);
    assert(!failedMsg, `the editor did not start: ${failedMsg}`);
    await settle();
    const s = await state();
    assert(s.kind === 'synthesize' && Object.keys(s.request).length === 0, `initial state is not the average head: ${JSON.stringify(s)}`);
    first = await canvasShot();
    const st = stats(first);
    assert(st.sd > 10, `the canvas looks blank (luminance sd ${st.sd.toFixed(2)})`);
    const prov = await page.evaluate(() => window.__facesynth.provenance());
    assert(prov?.kind === 'synthesize' && prov.resolved?.features?.nose?.measurements?.nose_width > 0, 'no provenance with resolved nose measurements');
    const completed = await page.locator('#n-m-nose-nose_width').inputValue();
    assert(Math.abs(Number(completed) - prov.resolved.features.nose.measurements.nose_width) < 0.06, `the nose-width box shows ${completed}, the server completed ${prov.resolved.features.nose.measurements.nose_width}`);
    return `canvas ${first.width}×${first.height}, luminance sd ${st.sd.toFixed(1)}; completed nose width ${completed} mm shown`;
  });

  await check('every control has a label and is reachable by keyboard', async () => {
    const problems = await page.evaluate(() => {
      const bad = [];
      for (const e of document.querySelectorAll('input, select, textarea, button')) {
        if (e.type === 'hidden') continue;
        const name = e.labels?.length ? [...e.labels].map((l) => l.textContent.trim()).join(' ') : e.getAttribute('aria-label') || (e.tagName === 'BUTTON' ? e.textContent.trim() : '');
        if (!name) bad.push(`${e.tagName.toLowerCase()}#${e.id || '?'} has no label`);
        if (e.tabIndex < 0) bad.push(`${e.tagName.toLowerCase()}#${e.id || '?'} is out of the tab order`);
      }
      const sliders = document.querySelectorAll('input[type=range]').length;
      return { bad, sliders, live: !!document.querySelector('[aria-live]') };
    });
    assert(problems.bad.length === 0, problems.bad.slice(0, 10).join('; '));
    assert(problems.sliders >= 4 * 2, `only ${problems.sliders} sliders`);
    assert(problems.live, 'no aria-live status');
    return `${problems.sliders} sliders`;
  });

  await check('at phone width (360×740) the rows stack and the view stays in sight while the controls scroll', async () => {
    const phone = await context.newPage();
    try {
      await phone.setViewportSize({ width: 360, height: 740 });
      await phone.goto(base, { waitUntil: 'load' });
      await phone.waitForFunction(() => window.__facesynth?.ready === true || window.__facesynth?.failed, null, { timeout: args.timeout * 2 });
      const track = await phone.locator('#m-nose-nose_width').boundingBox();
      assert(track && track.width >= 200, `the nose-width slider's track is ${track?.width.toFixed(0)} px wide (at least 200 wanted)`);
      const label = await phone.locator('label[for="m-nose-nose_width"]').boundingBox();
      assert(label.y + label.height <= track.y + 1, 'the label is not on a line of its own above the slider');
      const overflow = await phone.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
      assert(overflow <= 0, `the page is ${overflow} px wider than the screen`);
      // scroll the controls (the chin's sliders, far down), then a slider is used
      const far = phone.locator('#c-chin');
      await far.scrollIntoViewIfNeeded();
      await far.focus();
      const inView = await phone.evaluate(() => {
        const r = document.getElementById('view').getBoundingClientRect();
        const s = document.getElementById('c-chin').getBoundingClientRect();
        return { top: r.top, bottom: r.bottom, height: r.height, scrollY: window.scrollY, slider: s.top >= r.bottom && s.bottom <= window.innerHeight, h: window.innerHeight };
      });
      assert(inView.scrollY > 500, `the page did not scroll (scrollY ${inView.scrollY})`);
      assert(inView.top >= 0 && inView.bottom <= inView.h && inView.height >= 150, `the view is out of sight after scrolling: ${JSON.stringify(inView)}`);
      assert(inView.slider, `the focused chin slider is hidden under the view: ${JSON.stringify(inView)}`);
      return `track ${track.width.toFixed(0)} px; after scrolling ${inView.scrollY.toFixed(0)} px the view is at ${inView.top.toFixed(0)}–${inView.bottom.toFixed(0)} px`;
    } finally {
      await phone.close();
    }
  });

  let moved;
  await check('moving the nose-width slider fires a request and changes the canvas', async () => {
    const before = editorRequests().length;
    const slider = page.locator('#m-nose-nose_width');
    await slider.scrollIntoViewIfNeeded();
    const box = await slider.boundingBox();
    const [min, max, value] = await slider.evaluate((e) => [Number(e.min), Number(e.max), Number(e.value)]);
    const thumb = 7; // half the thumb (style.css --thumb)
    const xOf = (v) => box.x + thumb + ((box.width - 2 * thumb) * (v - min)) / (max - min);
    const y = box.y + box.height / 2;
    await page.mouse.move(xOf(value), y);
    await page.mouse.down();
    const target = min + 0.92 * (max - min);
    for (let i = 1; i <= 12; i++) {
      await page.mouse.move(xOf(value + ((target - value) * i) / 12), y);
      await page.waitForTimeout(25);
    }
    await page.mouse.up();
    await settle();
    const reqs = editorRequests().slice(before);
    assert(reqs.length > 0, 'no request was sent');
    const last = reqs[reqs.length - 1];
    assert(last.path.endsWith('/v1/synthesize'), `the last request went to ${last.path}`);
    const w = last.body?.features?.nose?.measurements?.nose_width;
    assert(typeof w === 'number' && Math.abs(w - target) < 1, `the last request's nose_width is ${w}, expected about ${target.toFixed(1)}`);
    const s = await state();
    assert(Math.abs(noseWidth(s) - w) < 1e-9, 'the page state does not hold the new nose width');
    moved = await canvasShot();
    const d = diff(first, moved);
    assert(d.changed > 0.002, `the canvas did not change (${fmt(d)})`);
    const drafts = reqs.filter((r) => r.body?.output?.level === 1).length;
    return `${reqs.length} request(s) (${drafts} level-1 while dragging), nose_width ${w.toFixed(1)} mm; ${fmt(d)}`;
  });

  await check('undo restores the previous parameters and image; redo re-applies', async () => {
    await page.keyboard.press('Control+z');
    await settle();
    let s = await state();
    assert(s.kind === 'synthesize' && Object.keys(s.request).length === 0, `after undo the state is ${JSON.stringify(s)}`);
    const back = await canvasShot();
    const d = diff(first, back);
    assert(d.mean < 0.5 && d.changed < 0.002, `the image after undo differs from the first one (${fmt(d)})`);
    await page.keyboard.press('Control+Shift+z');
    await settle();
    s = await state();
    assert(noseWidth(s) !== undefined, 'redo did not bring the nose width back');
    const again = diff(moved, await canvasShot());
    assert(again.mean < 0.5, `the image after redo differs from the edited one (${fmt(again)})`);
    await page.locator('#undo').click();
    await settle();
    s = await state();
    assert(Object.keys(s.request).length === 0, 'the Undo button did not undo');
    return `after undo ${fmt(d)}`;
  });

  await check('a slider works from the keyboard', async () => {
    const slider = page.locator('#m-nose-nose_height');
    await slider.focus();
    const before = Number(await slider.inputValue());
    for (let i = 0; i < 3; i++) await page.keyboard.press('ArrowRight');
    await settle();
    const s = await state();
    const h = s.request.features?.nose?.measurements?.nose_height;
    assert(typeof h === 'number' && h > before, `arrow keys did not raise the nose height (${before} → ${h})`);
    const visible = await slider.evaluate((e) => e.matches(':focus-visible') && getComputedStyle(e).outlineStyle !== 'none');
    assert(visible, 'the focused slider shows no focus outline');
    for (let i = 0; i < 3; i++) await page.keyboard.press('Control+z');
    await settle();
    assert(Object.keys((await state()).request).length === 0, 'three undos did not return to the average head');
    return `nose height ${before.toFixed(1)} → ${h.toFixed(1)} mm, then undone`;
  });

  const history = () => page.evaluate(() => window.__facesynth.history());
  const errors = () => page.evaluate(() => window.__facesynth.errors);
  const isAverage = (s) => s.kind === 'synthesize' && Object.keys(s.request).length === 0;
  const enter = async (selector, value) => {
    const box = page.locator(selector);
    await box.fill(String(value));
    await box.press('Enter');
    await settle();
  };

  await check('an out-of-range value is refused next to its control, not committed; a later edit elsewhere works', async () => {
    const h0 = await history();
    const before = editorRequests().length;
    await enter('#n-m-nose-nose_width', 95);
    const msg = (await page.locator('#err-m-nose-nose_width').textContent())?.trim();
    assert(msg && /nose_width/.test(msg), `no error next to the nose-width control (got "${msg}")`);
    assert((await page.locator('#n-m-nose-nose_width').getAttribute('aria-invalid')) === 'true', 'the control is not marked aria-invalid');
    const h1 = await history();
    assert(h1.length === h0.length && h1.index === h0.index, `the refused value went into the history (${JSON.stringify(h0)} → ${JSON.stringify(h1)})`);
    assert(isAverage(await state()), `the state holds the refused value: ${JSON.stringify(await state())}`);
    assert(editorRequests().length === before, 'the refused value was sent');
    // the next edit of another control goes through, without the refused value
    const errs = await errors();
    await enter('#n-m-nose-nose_height', 57);
    const s = await state();
    assert(s.request.features?.nose?.measurements?.nose_height === 57 && noseWidth(s) === undefined, `state after the second edit: ${JSON.stringify(s)}`);
    const last = editorRequests().at(-1);
    assert(last && last.body?.features?.nose?.measurements?.nose_width === undefined, `the second edit re-sent nose_width: ${JSON.stringify(last?.body)}`);
    assert((await errors()) === errs, 'the second edit was refused');
    assert((await page.locator('#error').textContent()) === '', 'an error is still shown');
    assert(Number(await page.locator('#n-m-nose-nose_width').inputValue()) < 60, 'the nose-width box still shows the refused value');
    await page.locator('#undo').click();
    await settle();
    assert(isAverage(await state()), 'undo did not return to the average head');
    return `"${msg}"`;
  });

  await check('a state the service refuses leaves the history; the next edit elsewhere works', async () => {
    const h0 = await history();
    const detail = 'nose_height 58.5 is refused (a test answer)';
    await page.route(
      '**/v1/synthesize',
      (route) =>
        route.fulfill({
          status: 422,
          contentType: 'application/problem+json',
          body: JSON.stringify({ type: 'https://facesynth.invalid/problems/invalid-field', title: 'Invalid field', status: 422, detail, pointer: '/features/nose/measurements/nose_height' }),
        }),
      { times: 1 },
    );
    await enter('#n-m-nose-nose_height', 58.5); // not 57 (above): that answer is in the page's cache
    const msg = (await page.locator('#err-m-nose-nose_height').textContent())?.trim();
    assert(msg?.includes(detail), `no error next to the nose-height control (got "${msg}")`);
    const h1 = await history();
    assert(h1.length === h0.length && h1.index === h0.index, `the refused state stayed in the history (${JSON.stringify(h0)} → ${JSON.stringify(h1)})`);
    assert(isAverage(await state()), `the controls hold the refused state: ${JSON.stringify(await state())}`);
    assert(!(await page.locator('#download').isDisabled()), 'Download is disabled though the face shown matches the controls');
    const errs = await errors();
    await enter('#n-m-nose-nose_width', 35);
    const s = await state();
    assert(noseWidth(s) === 35 && s.request.features.nose.measurements.nose_height === undefined, `state after the next edit: ${JSON.stringify(s)}`);
    assert((await errors()) === errs && (await page.locator('#error').textContent()) === '', 'the next edit was refused');
    await page.locator('#undo').click();
    await settle();
    assert(isAverage(await state()), 'undo did not return to the average head');
    return `"${msg}"`;
  });

  await check('a slow answer shows "Synthesizing…"; Random nose before the random face arrives waits for it', async () => {
    let released = false;
    await page.route(
      '**/v1/synthesize',
      async (route) => {
        await new Promise((r) => setTimeout(r, 1500));
        released = true;
        await route.continue();
      },
      { times: 1 },
    );
    await page.locator('#random').click();
    await page.waitForFunction(
      () => document.getElementById('status').textContent === 'Synthesizing…' && document.getElementById('view').getAttribute('aria-busy') === 'true',
      null,
      { timeout: 5000 },
    );
    assert(await page.locator('#download').isDisabled(), 'Download is enabled while the face is not the one on the controls');
    await page.locator('#random-nose').click();
    const waiting = await page.locator('#status').textContent();
    assert(!released, 'the delayed answer came too early for this check');
    assert(/^Waiting/.test(waiting), `Random nose did not wait for the random face (status "${waiting}")`);
    await settle();
    assert((await page.locator('#view').getAttribute('aria-busy')) === null, 'aria-busy is still set');
    assert(/^Face shown/.test(await page.locator('#status').textContent()), `status "${await page.locator('#status').textContent()}"`);
    assert(!(await page.locator('#download').isDisabled()), 'Download is disabled after the face arrived');
    const s = await state();
    assert(JSON.stringify(s.request.random?.features) === '["nose"]', `state after Random nose: ${JSON.stringify(s)}`);
    // the other three are the random face's values (not the average's), measurements only
    await page.locator('#undo').click();
    await settle();
    const face = (await page.evaluate(() => window.__facesynth.provenance())).resolved.features;
    assert(face.eyes.shape === 'random', `after undo the face is not the random face (${face.eyes.shape})`);
    for (const f of ['eyes', 'mouth', 'chin']) {
      const baked = s.request.features?.[f];
      assert(baked?.measurements && !baked.texture, `${f}: ${JSON.stringify(baked)}`);
      for (const [id, v] of Object.entries(face[f].measurements)) assert(Math.abs(baked.measurements[id] - v) < 1e-6, `${f}.${id}: baked ${baked.measurements[id]}, the random face has ${v}`);
    }
    await page.locator('#undo').click();
    await settle();
    assert(isAverage(await state()), 'two undos did not return to the average head');
    return `while waiting: "${waiting}"`;
  });

  let imported;
  await check('a preset import changes the nose', async () => {
    await page.waitForFunction(() => window.__facesynth.thumbs.done === window.__facesynth.thumbs.total);
    const btn = page.locator('#preset-nose-3');
    assert((await btn.count()) === 1, 'no button for preset nose-3');
    await btn.scrollIntoViewIfNeeded();
    const thumbs = await page.evaluate(() => window.__facesynth.thumbs);
    await btn.click();
    await settle();
    const s = await state();
    assert(s.kind === 'transfer' && s.request.features.some((it) => it.feature === 'nose' && it.from.preset === 'nose-3'), `state after import: ${JSON.stringify(s)}`);
    const mode = s.request.features.find((it) => it.feature === 'nose').mode;
    assert(mode === 'measurements', `the import's mode is "${mode}", not the API's default "measurements"`);
    const prov = await page.evaluate(() => window.__facesynth.provenance());
    const r = prov?.resolved?.features;
    assert(prov?.kind === 'transfer', 'the face shown is not a transfer');
    assert(r?.nose?.shape && r.nose.shape !== 'base', `the nose shape is "${r?.nose?.shape}"`);
    for (const f of ['eyes', 'mouth', 'chin']) assert(r[f]?.shape === 'base', `${f} changed too (${r[f]?.shape})`);
    await page.locator('#reset-view').click();
    await settle();
    imported = await canvasShot();
    const d = diff(first, imported);
    assert(d.changed > 0.002, `the canvas did not change (${fmt(d)})`);
    assert(Math.abs(d.cx - 0.5) < 0.15, `the change is not centred on the face (centre at ${d.cx.toFixed(2)}, ${d.cy.toFixed(2)})`);
    return `${thumbs.done}/${thumbs.total} thumbnails; mode ${mode}, nose shape ${r.nose.shape}; ${fmt(d)}, centred at (${d.cx.toFixed(2)}, ${d.cy.toFixed(2)})`;
  });

  await check('the download yields a valid .glb', async () => {
    const [download] = await Promise.all([page.waitForEvent('download'), page.locator('#download').click()]);
    const name = download.suggestedFilename();
    const file = join(downloads, name || 'face.glb');
    await download.saveAs(file);
    const bytes = readFileSync(file);
    assert(bytes.length > 20, `the download is ${bytes.length} bytes`);
    assert(bytes.toString('latin1', 0, 4) === 'glTF', `magic is ${JSON.stringify(bytes.toString('latin1', 0, 4))}, not "glTF"`);
    assert(bytes.readUInt32LE(4) === 2, `GLB version ${bytes.readUInt32LE(4)}, not 2`);
    assert(bytes.readUInt32LE(8) === bytes.length, `GLB length field ${bytes.readUInt32LE(8)} ≠ file size ${bytes.length}`);
    const json = JSON.parse(bytes.toString('utf8', 20, 20 + bytes.readUInt32LE(12)));
    const prov = json.asset?.extras?.facesynth;
    assert(prov?.kind === 'transfer' && prov.request?.features?.[0]?.from?.preset === 'nose-3', 'the download is not the face shown');
    assert(/\.glb$/.test(name), `file name "${name}"`);
    const validator = join(repo, 'tools', 'gltf-validator', 'validate.mjs');
    let note = 'tools/gltf-validator not present';
    if (existsSync(validator)) {
      if (!existsSync(join(repo, 'tools', 'gltf-validator', 'node_modules', 'gltf-validator'))) {
        note = 'glTF-Validator not installed (npm ci --prefix tools/gltf-validator): skipped';
      } else {
        const run = spawnSync(process.execPath, [validator, file], { encoding: 'utf8' });
        const out = `${run.stdout}${run.stderr}`.trim();
        assert(run.status === 0, `glTF-Validator failed:\n${out}`);
        note = out.split('\n')[0];
      }
    }
    return `${name}, ${bytes.length} bytes; ${note}`;
  });

  await check('restoring pasted provenance reproduces the face', async () => {
    const prov = await page.evaluate(() => window.__facesynth.provenance());
    await page.locator('#reset-all').click();
    await settle();
    assert((await state()).kind === 'synthesize', 'reset all did not reset');
    await page.locator('#restore-details > summary').click();
    await page.locator('#restore-text').fill(JSON.stringify(prov));
    await page.locator('#restore').click();
    await settle();
    const s = await state();
    assert(s.kind === 'transfer' && s.request.features[0]?.from?.preset === 'nose-3', `restored state ${JSON.stringify(s)}`);
    const d = diff(imported, await canvasShot());
    assert(d.mean < 0.5, `the restored face differs (${fmt(d)})`);
    // a pasted object that is not a state is refused and stays out of the history
    const h0 = await history();
    await page.locator('#restore-text').fill('{"bogus":1}');
    await page.locator('#restore').click();
    await settle();
    const msg = (await page.locator('#err-restore').textContent())?.trim();
    assert(/bogus/.test(msg ?? ''), `no error for {"bogus":1} (got "${msg}")`);
    const h1 = await history();
    assert(h1.length === h0.length && h1.index === h0.index, '{"bogus":1} went into the history');
    await page.locator('#restore-details > summary').click();
    return `${fmt(d)}; {"bogus":1}: "${msg}"`;
  });

  await check('a second, partial import of the same feature is accepted', async () => {
    const errs = await errors();
    await page.locator('#imp-texture').uncheck();
    await page.locator('#preset-nose-5').click();
    await settle();
    await page.locator('#imp-texture').check();
    const s = await state();
    const items = s.request.features.filter((it) => it.feature === 'nose');
    assert(items.length === 1 && items[0].from.preset === 'nose-5' && items[0].shape === true && items[0].texture === false, `nose items: ${JSON.stringify(items)}`);
    assert(s.request.source?.features?.nose?.texture, `the earlier texture was not kept as attributes: ${JSON.stringify(s.request.source)}`);
    assert((await errors()) === errs && (await page.locator('#error').textContent()) === '', `refused: ${await page.locator('#error').textContent()}`);
    const prov = await page.evaluate(() => window.__facesynth.provenance());
    assert(prov?.kind === 'transfer' && prov.request.features.length === 1 && prov.request.features[0].from.preset === 'nose-5', `the face shown is not the new import: ${JSON.stringify(prov?.request)}`);
    return `nose shape ${prov.resolved.features.nose.shape}, texture ${prov.resolved.features.nose.texture}`;
  });

  const started = () => page.waitForFunction(() => window.__facesynth?.ready === true || window.__facesynth?.failed, null, { timeout: args.timeout * 2 });

  await check('a reload brings the state back from the address: the same request, the same face', async () => {
    await page.locator('#reset-view').click();
    await settle();
    const s0 = await state();
    assert(s0.kind === 'transfer', `expected the transfer state of the check above, got ${JSON.stringify(s0)}`);
    const hash = await page.evaluate(() => location.hash);
    assert(/^#state=[A-Za-z0-9_-]+$/.test(hash), `the address holds no state: "${hash}"`);
    const finals = () => editorRequests().filter((r) => r.body?.output?.level === 2);
    const sent = finals().at(-1);
    const { output, ...request } = sent.body;
    assert(canonical(request) === canonical(s0.request), 'the last request sent is not the state on the controls');
    const etag0 = await page.evaluate(() => window.__facesynth.etag());
    const shot0 = await canvasShot();
    const n = editorRequests().length;
    await page.reload({ waitUntil: 'load' });
    await started();
    await settle();
    const again = editorRequests().slice(n);
    assert(again.length >= 1, 'no request after the reload');
    assert(canonical(again[0].body) === canonical(sent.body), `the first request after the reload differs:\n  before ${canonical(sent.body)}\n  after  ${canonical(again[0].body)}`);
    assert(canonical(await state()) === canonical(s0), `the state after the reload differs: ${JSON.stringify(await state())}`);
    const etag1 = await page.evaluate(() => window.__facesynth.etag());
    assert(etag1 && etag1 === etag0, `ETag ${etag0} before the reload, ${etag1} after`);
    const d = diff(shot0, await canvasShot());
    assert(d.mean < 0.5, `the face after the reload differs (${fmt(d)})`);
    const h = await history();
    assert(h.index === 1 && h.length === 2, `after the reload the history is ${JSON.stringify(h)} (the link's state on top of the average head wanted)`);
    return `${hash.length - 7} characters of state; ${again.length} request(s); ETag ${etag1.slice(0, 12)}…; ${fmt(d)}`;
  });

  await check('a link whose state is not one is refused with a message, and the page starts from the average head', async () => {
    await page.goto('about:blank');
    await page.goto(`${base}#state=${Buffer.from('not a state').toString('base64url')}`, { waitUntil: 'load' });
    await started();
    await settle();
    const msg = (await page.locator('#error').textContent())?.trim();
    assert(/link.*could not be restored/.test(msg ?? '') && (await page.locator('#error').isVisible()), `no visible message for the bad link (got "${msg}")`);
    assert(isAverage(await state()), `the page did not start from the average head: ${JSON.stringify(await state())}`);
    const hash = await page.evaluate(() => location.hash);
    assert(hash === '', `the bad state is still in the address ("${hash}")`);
    return `"${msg}"`;
  });

  await check('a failed GET v1/model at start is tried again: the page recovers by itself, and after 5 failures offers Retry', async () => {
    // one failure: the page recovers by itself (after 0.5 s)
    await page.route('**/v1/model', (route) => route.abort('failed'), { times: 1 });
    const t0 = Date.now();
    await page.reload({ waitUntil: 'load' });
    await started();
    const failedMsg = await page.evaluate(() => window.__facesynth.failed);
    assert(!failedMsg, `the editor did not recover from one failed GET v1/model: ${failedMsg}`);
    await settle();
    const recovered = Date.now() - t0;
    // five failures: the backoff (0.5 + 1 + 2 + 4 s) ends with the reason and a Retry button
    await page.route('**/v1/model', (route) => route.abort('failed'), { times: 5 });
    await page.reload({ waitUntil: 'load' });
    const retry = page.locator('#retry');
    await retry.waitFor({ state: 'visible', timeout: 20_000 });
    const msg = (await page.locator('#error').textContent())?.trim();
    assert(/Network error: the service did not answer/.test(msg ?? '') && !/Failed to fetch/.test(msg), `the reason shown is "${msg}"`);
    await retry.click();
    await started();
    assert(!(await page.evaluate(() => window.__facesynth.failed)), 'Retry did not start the editor');
    await settle();
    assert(await retry.isHidden(), 'the Retry button is still shown');
    assert((await page.locator('#error').textContent()) === '', 'the error is still shown');
    return `recovered in ${recovered} ms; after 5 failures: "${msg}", Retry worked`;
  });

  await check('a 502 HTML answer to a synthesis shows "Service error (502)" and Retry sends it again', async () => {
    await page.route(
      '**/v1/synthesize',
      (route) => route.fulfill({ status: 502, contentType: 'text/html', body: '<html><head><title>502 Bad Gateway</title></head><body><h1>502 Bad Gateway</h1></body></html>' }),
      { times: 1 },
    );
    await enter('#n-m-nose-nose_width', 41.5);
    const msg = (await page.locator('#error').textContent())?.trim();
    assert(msg === 'Service error (502)', `the message is "${msg}"`);
    const status = await page.locator('#status').textContent();
    assert(!/HTTP 502|Refused/.test(status), `status "${status}"`);
    assert(noseWidth(await state()) === 41.5, 'the edit was dropped after a 502 (it is not the request\'s fault)');
    assert(await page.locator('#download').isDisabled(), 'Download is enabled without the face');
    await page.locator('#retry').click();
    await settle();
    assert((await page.locator('#error').textContent()) === '', `still an error after Retry: ${await page.locator('#error').textContent()}`);
    assert(!(await page.locator('#download').isDisabled()), 'the face did not arrive after Retry');
    await page.locator('#undo').click();
    await settle();
    assert(isAverage(await state()), 'undo did not return to the average head');
    return `"${msg}"; status "${status}"`;
  });

  await check('profile, orbit, shaded and reset view', async () => {
    await page.locator('#view').focus();
    const front = await canvasShot();
    await page.keyboard.press('p');
    await settle();
    const profile = diff(front, await canvasShot());
    assert(profile.changed > 0.05, `the profile key did not turn the head (${fmt(profile)})`);
    await page.keyboard.press('t');
    await settle();
    assert(!(await page.locator('#textured').isChecked()), 'the T key did not switch to shaded');
    const shaded = diff(front, await canvasShot());
    await page.keyboard.press('t');
    await page.locator('#reset-view').click();
    await settle();
    const reset = diff(front, await canvasShot());
    assert(reset.mean < 0.5, `reset view did not come back to the front view (${fmt(reset)})`);
    const box = await page.locator('#view').boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    for (let i = 1; i <= 5; i++) await page.mouse.move(box.x + box.width / 2 - i * 18, box.y + box.height / 2 - i * 3);
    await page.mouse.up();
    await settle();
    const orbit = diff(front, await canvasShot());
    assert(orbit.changed > 0.05, `dragging the view did not orbit (${fmt(orbit)})`);
    return `profile ${fmt(profile)}; shaded ${fmt(shaded)}; orbit ${fmt(orbit)}`;
  });

  await check('F, P, R and T do nothing with a slider focused; on the view they work, and the arrow keys orbit', async () => {
    await page.locator('#profile').click();
    await settle();
    const profile = await canvasShot();
    const slider = page.locator('#m-nose-nose_height');
    await slider.focus();
    const value = await slider.inputValue();
    const s0 = await state();
    for (const k of ['f', 'r', 't']) await page.keyboard.press(k);
    await settle();
    const onSlider = diff(profile, await canvasShot());
    assert(onSlider.mean < 0.5, `keys pressed on a slider changed the view (${fmt(onSlider)})`);
    assert(await page.locator('#textured').isChecked(), 'T on a slider switched the texture off');
    assert((await slider.inputValue()) === value && canonical(await state()) === canonical(s0), 'the keys changed the slider or the state');
    await page.locator('#view').focus();
    await page.keyboard.press('f');
    await settle();
    const front = await canvasShot();
    const toFront = diff(profile, front);
    assert(toFront.changed > 0.05, `F on the view did not turn it to the front (${fmt(toFront)})`);
    const y0 = await page.evaluate(() => window.scrollY);
    for (let i = 0; i < 4; i++) await page.keyboard.press('ArrowLeft');
    await settle();
    const orbit = diff(front, await canvasShot());
    assert(orbit.changed > 0.05, `the arrow keys on the view did not orbit (${fmt(orbit)})`);
    assert((await page.evaluate(() => window.scrollY)) === y0, 'the arrow keys scrolled the page');
    await page.keyboard.press('r');
    await settle();
    const back = diff(front, await canvasShot());
    assert(back.mean < 0.5, `R on the view did not reset it (${fmt(back)})`);
    return `on the slider ${fmt(onSlider)}; F on the view ${fmt(toFront)}; 4 × ArrowLeft ${fmt(orbit)}`;
  });

  await check(`a screenshot is saved to ${args.screenshot}`, async () => {
    mkdirSync(dirname(screenshotPath), { recursive: true });
    // An edited face in a three-quarter view says more about the editor than the average.
    await page.locator('#preset-nose-3').click();
    await settle();
    await page.locator('#view').focus();
    for (let i = 0; i < 6; i++) await page.keyboard.press('ArrowLeft');
    await settle();
    await page.locator('#feature-nose').evaluate((e) => e.scrollIntoView({ block: 'start' }));
    await page.evaluate(() => document.activeElement?.blur());
    const view = await page.locator('#view').boundingBox();
    await page.mouse.move(view.x + view.width / 2, view.y + view.height / 2); // no button shown hovered
    await settle();
    await page.screenshot({ path: screenshotPath });
    return screenshotPath;
  });

  await check('no script errors in the page', async () => {
    // the refused value, the 502 and the failed GET v1/model above
    const real = pageErrors.filter((e) => !/status of (422|502)|ERR_FAILED/.test(e));
    assert(real.length === 0, real.slice(0, 5).join('; '));
  });
} catch (err) {
  if (!(err instanceof Stop)) {
    failed++;
    console.log(`FAIL e2e: ${err?.stack ?? err}`);
  }
} finally {
  await context?.close().catch(() => {});
  rmSync(userDataDir, { recursive: true, force: true });
  rmSync(downloads, { recursive: true, force: true });
}
const passed = results.filter((r) => r.ok).length;
console.log(`e2e: ${passed} passed, ${failed} failed`);
exitCode = failed ? 1 : 0;
process.exit(exitCode);
