// Talking to the service: relative URLs only (the page is served by the service itself).

import { canonical } from './state.js';

const KEY_STORAGE = 'facesynth.apiKey';

/** An answer that is not 2xx. `isProblem`: its body is a problem (RFC 9457: a JSON object
 * with a title or detail), not, say, a proxy's HTML page. */
export class ProblemError extends Error {
  constructor(status, problem) {
    const isProblem = !!problem && typeof problem === 'object' && !Array.isArray(problem) && (typeof problem.title === 'string' || typeof problem.detail === 'string');
    super((isProblem && (problem.detail || problem.title)) || `HTTP ${status}`);
    this.status = status;
    this.isProblem = isProblem;
    this.problem = isProblem ? problem : {};
    this.pointer = isProblem ? problem.pointer : undefined;
  }
}

/** No answer at all: fetch failed (connection refused or reset, DNS, CORS, offline). */
export class NetworkError extends Error {
  constructor(cause) {
    super('Network error: the service did not answer');
    this.name = 'NetworkError';
    this.cause = cause;
  }
}

/** The message shown for a failed request. */
export function errorText(err) {
  if (err instanceof NetworkError) return `${err.message}.`;
  if (err instanceof ProblemError) {
    if (err.status === 401) return keyPrompt(!!err.keySent, err);
    if (err.isProblem) return `${err.problem.title || 'Refused'} (${err.status}): ${err.message}`;
    return err.status >= 500 ? `Service error (${err.status})` : `Refused (${err.status})`;
  }
  return `Failed: ${err?.message ?? err}`;
}

/** What to say on a 401: the key sent was refused, or the service needs one. */
export function keyPrompt(keySent, err) {
  const detail = err?.isProblem && err.problem.detail ? ` (${err.problem.detail})` : '';
  return keySent
    ? `The API key was refused (401)${detail}: enter another one above.`
    : `This service needs an API key (401)${detail}: enter it above.`;
}

/** Worth sending again unchanged: no answer, a timeout, too many requests, or a 5xx. */
export function retryable(err) {
  if (err instanceof NetworkError) return true;
  return err instanceof ProblemError && (err.status >= 500 || err.status === 408 || err.status === 429);
}

/** fetch, with a failure to get any answer as a NetworkError (an abort stays an AbortError). */
async function request(path, init) {
  try {
    return await fetch(path, init);
  } catch (err) {
    if (err?.name === 'AbortError') throw err;
    throw new NetworkError(err);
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

async function problemOf(res, sentHeaders) {
  let body = null;
  try {
    body = await res.json();
  } catch {
    /* not JSON */
  }
  const err = new ProblemError(res.status, body);
  err.retryAfter = Number(res.headers.get('Retry-After')) || 0;
  err.keySent = !!sentHeaders?.Authorization;
  return err;
}

export async function getJson(path) {
  const h = headers({ Accept: 'application/json' });
  const res = await request(path, { headers: h });
  if (!res.ok) throw await problemOf(res, h);
  return res.json();
}

/** POST a request; resolves to { bytes, etag, filename, ms }. */
export async function postGlb(path, body, signal, extraHeaders = {}) {
  const t0 = performance.now();
  const h = headers({ 'Content-Type': 'application/json', Accept: 'model/gltf-binary, application/problem+json', ...extraHeaders });
  const res = await request(path, { method: 'POST', headers: h, body: JSON.stringify(body), signal });
  if (!res.ok) throw await problemOf(res, h);
  let bytes;
  try {
    bytes = await res.arrayBuffer();
  } catch (err) {
    if (err?.name === 'AbortError') throw err;
    throw new NetworkError(err); // the connection broke off in the body
  }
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
