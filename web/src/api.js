// Talking to the service: relative URLs only (the page is served by the service itself).

import { canonical } from './state.js';

const KEY_STORAGE = 'facesynth.apiKey';

export class ProblemError extends Error {
  constructor(status, problem) {
    super(problem?.detail || problem?.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem ?? {};
    this.pointer = problem?.pointer;
  }
}

export function apiKey() {
  try {
    return sessionStorage.getItem(KEY_STORAGE) || '';
  } catch {
    return '';
  }
}

export function setApiKey(key) {
  try {
    if (key) sessionStorage.setItem(KEY_STORAGE, key);
    else sessionStorage.removeItem(KEY_STORAGE);
  } catch {
    /* storage unavailable: the key lives for this request only */
  }
}

function headers(extra = {}) {
  const h = { ...extra };
  const key = apiKey();
  if (key) h.Authorization = `Bearer ${key}`;
  return h;
}

async function problemOf(res) {
  let body = null;
  try {
    body = await res.json();
  } catch {
    /* not JSON */
  }
  const err = new ProblemError(res.status, body);
  err.retryAfter = Number(res.headers.get('Retry-After')) || 0;
  return err;
}

export async function getJson(path) {
  const res = await fetch(path, { headers: headers({ Accept: 'application/json' }) });
  if (!res.ok) throw await problemOf(res);
  return res.json();
}

/** POST a request; resolves to { bytes, etag, filename, ms }. */
export async function postGlb(path, body, signal, extraHeaders = {}) {
  const t0 = performance.now();
  const res = await fetch(path, {
    method: 'POST',
    headers: headers({ 'Content-Type': 'application/json', Accept: 'model/gltf-binary, application/problem+json', ...extraHeaders }),
    body: JSON.stringify(body),
    signal,
  });
  if (!res.ok) throw await problemOf(res);
  const bytes = await res.arrayBuffer();
  const ms = performance.now() - t0;
  const etag = (res.headers.get('ETag') || '').replace(/^W\//, '').replace(/"/g, '');
  return { bytes, etag, filename: filenameOf(res.headers.get('Content-Disposition'), etag), ms };
}

export function filenameOf(disposition, etag) {
  const m = /filename\*?=(?:UTF-8'')?"?([^";]+)"?/i.exec(disposition || '');
  if (m) return decodeURIComponent(m[1]).replace(/[\\/]/g, '_');
  return `face-${etag ? etag.slice(0, 12) : 'unsaved'}.glb`;
}

/** Responses by request body (bounded): undo and redo need no round trip. (The preset
 * thumbnails do not go through it: each is requested once.) */
export class ResponseCache {
  constructor(limit = 32) {
    this.limit = limit;
    this.map = new Map();
  }
  get(body) {
    const k = canonical(body);
    const v = this.map.get(k);
    if (v) {
      this.map.delete(k);
      this.map.set(k, v);
    }
    return v;
  }
  set(body, value) {
    const k = canonical(body);
    this.map.delete(k);
    this.map.set(k, value);
    while (this.map.size > this.limit) this.map.delete(this.map.keys().next().value);
  }
}

/**
 * Sends the face requests: drafts (while dragging) are throttled and coalesced — at most
 * one draft started per `throttleMs`, at most one draft in flight, and only the newest
 * one waiting — while finals go at once and abort everything older. Responses older than
 * the newest one shown, or than the newest final, are dropped (sequence numbers;
 * AbortController for the fetch itself). The clock and timers can be replaced (tests).
 */
export class Scheduler {
  constructor({ send, onResult, onError, onDrop, onBusy, throttleMs = 60, now = () => performance.now(), setTimer = (fn, ms) => setTimeout(fn, ms), clearTimer = (id) => clearTimeout(id) }) {
    this.send = send; // (job, signal, isCurrent) -> Promise<result>
    this.onResult = onResult;
    this.onDrop = onDrop;
    this.onError = onError;
    this.onBusy = onBusy;
    this.throttleMs = throttleMs;
    this.now = now;
    this.setTimer = setTimer;
    this.clearTimer = clearTimer;
    this.seq = 0;
    this.shownSeq = 0;
    this.finalSeq = 0;
    this.timer = null; // the throttle: set while a draft waits for its turn
    this.nextDraft = null; // the newest draft not yet let through by the throttle
    this.lastDraftAt = -Infinity;
    this.pending = null; // a draft waiting for the one in flight
    this.inFlight = new Map(); // seq -> { controller, draft }
  }

  request(job) {
    if (job.draft) {
      this.nextDraft = job;
      if (this.timer) return; // the timer sends the newest
      const wait = this.lastDraftAt + this.throttleMs - this.now();
      if (wait <= 0) this.releaseDraft();
      else {
        this.timer = this.setTimer(() => {
          this.timer = null;
          this.releaseDraft();
        }, wait);
      }
      return;
    }
    this.clearTimer(this.timer);
    this.timer = null;
    this.nextDraft = null;
    this.pending = null;
    for (const x of this.inFlight.values()) x.controller.abort();
    this.inFlight.clear();
    this.start(job);
  }

  /** The throttle lets the newest draft through: it starts, or waits for the draft in flight. */
  releaseDraft() {
    const job = this.nextDraft;
    this.nextDraft = null;
    if (!job) return;
    this.lastDraftAt = this.now();
    const draftBusy = [...this.inFlight.values()].some((x) => x.draft);
    if (draftBusy) this.pending = job;
    else this.start(job);
  }

  start(job) {
    const seq = ++this.seq;
    if (!job.draft) this.finalSeq = seq;
    const controller = new AbortController();
    this.inFlight.set(seq, { controller, draft: !!job.draft });
    this.onBusy?.(true);
    const current = () => seq > this.shownSeq && seq >= this.finalSeq;
    this.send(job, controller.signal, current).then(
      (result) => {
        if (current()) {
          this.shownSeq = seq;
          this.onResult(job, result);
        } else {
          this.onDrop?.(result);
        }
      },
      (err) => {
        if (err?.name === 'AbortError') return;
        if (seq === this.seq || (!job.draft && seq === this.finalSeq)) this.onError(job, err);
      },
    ).finally(() => {
      this.inFlight.delete(seq);
      if (this.pending && ![...this.inFlight.values()].some((x) => x.draft)) {
        const next = this.pending;
        this.pending = null;
        this.start(next);
      }
      if (this.inFlight.size === 0 && !this.pending && !this.timer) this.onBusy?.(false);
    });
  }
}
