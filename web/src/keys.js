// The page's keyboard shortcuts: which element may take which (pure: elements are read
// through tagName, type and isContentEditable only, so that node can test it).

const FORM_CONTROLS = new Set(['input', 'select', 'textarea', 'button', 'option', 'optgroup', 'fieldset', 'output', 'meter', 'progress']);
const INTERACTIVE = new Set(['a', 'summary', 'details', 'label', 'iframe', 'audio', 'video']);
const TEXT_INPUTS_NOT = new Set(['range', 'checkbox', 'radio', 'button', 'submit', 'reset', 'file', 'color', 'image']);

const tagOf = (el) => String(el?.tagName ?? '').toLowerCase();

/** Focus is in something that edits text (Ctrl+Z there is the field's own undo). */
export function isTyping(el) {
  const tag = tagOf(el);
  if (tag === 'textarea' || tag === 'select') return true;
  if (tag === 'input') return !TEXT_INPUTS_NOT.has(String(el.type ?? 'text').toLowerCase());
  return el?.isContentEditable === true;
}

/** The single-key shortcuts (F, P, R, T: no modifier) act only with focus on the view or on
 * no control at all (the body, or text such as the provenance box), never on a form
 * control, a link or a summary: there a letter key is the control's, or the user's
 * (WCAG 2.1.4, character key shortcuts). */
export function singleKeysAllowed(el) {
  if (!el) return true;
  const tag = tagOf(el);
  if (FORM_CONTROLS.has(tag) || INTERACTIVE.has(tag)) return false;
  return el.isContentEditable !== true;
}

/** The shortcut a keydown means, or null: 'undo' | 'redo' (Ctrl/Cmd, not while typing),
 * 'front' | 'profile' | 'reset-view' | 'textured' (a bare letter, see singleKeysAllowed). */
export function shortcutOf(e) {
  const k = String(e.key ?? '').toLowerCase();
  if ((e.ctrlKey || e.metaKey) && !e.altKey) {
    if (isTyping(e.target)) return null;
    if (k === 'z' && !e.shiftKey) return 'undo';
    if ((k === 'z' && e.shiftKey) || (k === 'y' && !e.shiftKey)) return 'redo';
    return null;
  }
  if (e.ctrlKey || e.metaKey || e.altKey || e.shiftKey || !singleKeysAllowed(e.target)) return null;
  return { f: 'front', p: 'profile', r: 'reset-view', t: 'textured' }[k] ?? null;
}

/** Orbit steps (radians: [azimuth, polar]) for an arrow key on the view, or null. Shift:
 * larger steps. The directions follow a mouse drag the same way. */
export function orbitStepOf(e) {
  if (e.ctrlKey || e.metaKey || e.altKey) return null;
  const step = ((e.shiftKey ? 15 : 5) * Math.PI) / 180;
  return { ArrowLeft: [step, 0], ArrowRight: [-step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] }[e.key] ?? null;
}
