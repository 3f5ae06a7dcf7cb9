// Unit tests of the request scheduler (node --test), with a fake clock and a fake send.
import assert from 'node:assert/strict';
import test from 'node:test';
import { NetworkError, ProblemError, Scheduler, errorText, filenameOf, getJson, keyPrompt, postGlb, retryable } from '../src/api.js';

/** A fake clock: timers fire only when the test advances it. */
class Clock {
  constructor() {
    this.t = 0;
    this.timers = new Map();
    this.id = 0;
  }
  now = () => this.t;
  setTimer = (fn, ms) => {
    const id = ++this.id;
    this.timers.set(id, { at: this.t + Math.max(0, ms), fn });
    return id;
  };
  clearTimer = (id) => {
    this.timers.delete(id);
  };
  /** Moves to time `to`, firing the timers due on the way (in time order). */
  async advance(to) {
    for (;;) {
      let next = null;
      for (const [id, x] of this.timers) if (x.at <= to && (!next || x.at < next[1].at)) next = [id, x];
      if (!next) break;
      this.timers.delete(next[0]);
      this.t = next[1].at;
      next[1].fn();
      await flush();
    }
    this.t = to;
    await flush();
  }
}

const flush = () => new Promise((r) => setImmediate(r));

/** A scheduler whose send answers after `latency` ms of fake time (0: at once). */
function setup({ latency = 0 } = {}) {
  const clock = new Clock();
  const sent = [];
  const shown = [];
  const s = new Scheduler({
    now: clock.now,
    setTimer: clock.setTimer,
    clearTimer: clock.clearTimer,
    send: (job, signal) => {
      sent.push({ job, at: clock.t, inFlightDrafts: [...s.inFlight.values()].filter((x) => x.draft).length });
      if (latency === 0) return Promise.resolve({ job });
      return new Promise((resolve, reject) => {
        clock.setTimer(() => resolve({ job }), latency);
        signal.addEventListener('abort', () => reject(Object.assign(new Error('aborted'), { name: 'AbortError' })));
      });
    },
    onResult: (job) => shown.push(job),
    onError: (job, err) => {
      throw err;
    },
  });
  return { clock, sent, shown, s };
}

/** Drafts 0, 1, 2, … every 16 ms (mouse rate) for `ms`, then waits `tail` ms. */
async function drag(clock, s, ms, tail = 0) {
  let n = 0;
  for (let t = 0; t < ms; t += 16) {
    await clock.advance(t);
    s.request({ draft: true, n: n++ });
  }
  await clock.advance(ms + tail);
  return n;
}

test('a continuous drag (a draft every 16 ms for 1 s) sends drafts while it lasts', async () => {
  const { clock, sent, s } = setup();
  const n = await drag(clock, s, 1000);
  const during = sent.filter((x) => x.at < 1000);
  assert.ok(during.length >= 10, `only ${during.length} drafts sent during a 1 s drag`);
  // throttled: never two drafts within the interval
  for (let i = 1; i < sent.length; i++) assert.ok(sent[i].at - sent[i - 1].at >= s.throttleMs, `drafts at ${sent[i - 1].at} and ${sent[i].at} ms`);
  // the first goes at once, and the newest one is sent in the end
  assert.equal(sent[0].at, 0);
  await clock.advance(2000);
  assert.equal(sent.at(-1).job.n, n - 1);
});

test('with slow answers: one draft in flight, the newest waiting, no draft lost at the end', async () => {
  const { clock, sent, shown, s } = setup({ latency: 150 });
  const n = await drag(clock, s, 1000);
  await clock.advance(3000);
  assert.ok(sent.length >= 5, `only ${sent.length} drafts sent`);
  assert.ok(sent.every((x) => x.inFlightDrafts === 1), 'two drafts were in flight at once');
  assert.equal(sent.at(-1).job.n, n - 1, 'the newest draft was not sent');
  assert.equal(shown.at(-1).n, n - 1, 'the newest draft was not shown');
  assert.equal(s.inFlight.size, 0);
  assert.equal(s.pending, null);
  assert.equal(s.timer, null);
});

test('a final goes at once, aborts the drafts, and a throttled draft is not sent after it', async () => {
  const { clock, sent, shown, s } = setup({ latency: 100 });
  s.request({ draft: true, n: 0 });
  await clock.advance(20);
  s.request({ draft: true, n: 1 }); // waits for the throttle
  assert.ok(s.timer);
  s.request({ draft: false, n: 'final' });
  assert.equal(sent.at(-1).job.n, 'final');
  await clock.advance(1000);
  assert.deepEqual(sent.map((x) => x.job.n), [0, 'final']);
  assert.deepEqual(shown.map((j) => j.n), ['final']);
});

test('file names come from Content-Disposition, or the ETag', () => {
  assert.equal(filenameOf('inline; filename="face-0123456789ab.glb"', 'x'), 'face-0123456789ab.glb');
  assert.equal(filenameOf(null, '0123456789abcdef'), 'face-0123456789ab.glb');
  assert.equal(filenameOf('', ''), 'face-unsaved.glb');
});

// ---------------------------------------------------------------- errors and their messages

/** Runs fn with a fake global fetch (and sessionStorage holding `key`, when given). */
async function withFetch(fake, fn, key) {
  const saved = { fetch: globalThis.fetch, storage: globalThis.sessionStorage };
  globalThis.fetch = fake;
  if (key !== undefined) globalThis.sessionStorage = { getItem: () => key, setItem() {}, removeItem() {} };
  try {
    return await fn();
  } finally {
    globalThis.fetch = saved.fetch;
    if (saved.storage === undefined) delete globalThis.sessionStorage;
    else globalThis.sessionStorage = saved.storage;
  }
}
const failure = (p) => p.then(() => assert.fail('expected a failure'), (err) => err);

test('no answer at all: a NetworkError, "Network error: the service did not answer", worth retrying', async () => {
  const err = await withFetch(
    () => Promise.reject(new TypeError('Failed to fetch')),
    () => failure(getJson('v1/model')),
  );
  assert.ok(err instanceof NetworkError, String(err));
  assert.equal(errorText(err), 'Network error: the service did not answer.');
  assert.ok(retryable(err));
  // an abort is not a network error
  const abort = await withFetch(
    () => Promise.reject(new DOMException('aborted', 'AbortError')),
    () => failure(postGlb('v1/synthesize', {}, undefined)),
  );
  assert.equal(abort.name, 'AbortError');
});

test('a 5xx whose body is not a problem (a proxy\'s HTML 502): "Service error (502)"', async () => {
  const err = await withFetch(
    async () => new Response('<html><body><h1>502 Bad Gateway</h1></body></html>', { status: 502, headers: { 'Content-Type': 'text/html' } }),
    () => failure(postGlb('v1/synthesize', {}, undefined)),
  );
  assert.ok(err instanceof ProblemError && !err.isProblem);
  assert.equal(errorText(err), 'Service error (502)');
  assert.ok(retryable(err));
  assert.equal(errorText(new ProblemError(404, null)), 'Refused (404)');
  assert.equal(errorText(new ProblemError(500, { error: 'x' })), 'Service error (500)', 'JSON, but not a problem');
});

test('a problem keeps its title and detail (and its pointer); a 422 is not retried', async () => {
  const problem = { type: 'https://facesynth.invalid/problems/invalid-field', title: 'Invalid field', status: 422, detail: 'nose_width 95 is outside', pointer: '/features/nose/measurements/nose_width' };
  const err = await withFetch(
    async () => new Response(JSON.stringify(problem), { status: 422, headers: { 'Content-Type': 'application/problem+json' } }),
    () => failure(postGlb('v1/synthesize', {}, undefined)),
  );
  assert.ok(err.isProblem);
  assert.equal(errorText(err), 'Invalid field (422): nose_width 95 is outside');
  assert.equal(err.pointer, problem.pointer);
  assert.ok(!retryable(err));
  assert.equal(errorText(new ProblemError(503, { title: 'Busy', detail: 'try later' })), 'Busy (503): try later');
});

test('a 401: "needs an API key" when none was sent, "the API key was refused" when one was', async () => {
  const answer = async () => new Response(JSON.stringify({ title: 'Unauthorized', status: 401, detail: 'a valid API key is required' }), { status: 401, headers: { 'Content-Type': 'application/problem+json' } });
  const none = await withFetch(answer, () => failure(getJson('v1/model')), '');
  assert.equal(none.keySent, false);
  assert.match(errorText(none), /^This service needs an API key \(401\)/);
  let sent;
  const wrong = await withFetch(
    async (path, init) => {
      sent = init.headers.Authorization;
      return answer();
    },
    () => failure(getJson('v1/model')),
    'wrong-key',
  );
  assert.equal(sent, 'Bearer wrong-key');
  assert.equal(wrong.keySent, true);
  assert.match(errorText(wrong), /^The API key was refused \(401\)/);
  assert.equal(keyPrompt(true), 'The API key was refused (401): enter another one above.');
});

test('a job that is stale when its answer arrives goes to onDrop, never to onResult (so onResult never gets the null send answers then)', async () => {
  const clock = new Clock();
  const results = [];
  const dropped = [];
  const resolvers = [];
  const s = new Scheduler({
    now: clock.now,
    setTimer: clock.setTimer,
    clearTimer: clock.clearTimer,
    // like main.js send(): null once the job is no longer current
    send: (job, signal, isCurrent) => new Promise((resolve) => resolvers.push(() => resolve(isCurrent() ? { job } : null))),
    onResult: (job, result) => results.push(result),
    onDrop: (result) => dropped.push(result),
    onError: (job, err) => {
      throw err;
    },
  });
  s.request({ draft: true, n: 0 }); // draft 0 in flight
  await clock.advance(100);
  s.request({ draft: true, n: 1 }); // waits for draft 0
  await clock.advance(200);
  resolvers[0]();
  await flush(); // draft 0 shown, draft 1 starts
  await clock.advance(300);
  s.request({ draft: true, n: 2 }); // waits for draft 1
  resolvers[1]();
  await flush(); // draft 1 shown, draft 2 starts
  s.request({ draft: false, n: 3 }); // a final: draft 2 is stale now
  resolvers[2](); // draft 2 answers after the final started: null
  resolvers[3]();
  await flush();
  assert.ok(results.every((r) => r !== null), `onResult got ${JSON.stringify(results)}`);
  assert.deepEqual(results.map((r) => r.job.n), [0, 1, 3]);
  assert.deepEqual(dropped, [null]);
});
