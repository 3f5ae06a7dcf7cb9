// Unit tests of the request scheduler (node --test), with a fake clock and a fake send.
import assert from 'node:assert/strict';
import test from 'node:test';
import { Scheduler, filenameOf } from '../src/api.js';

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
