// Values with their units, as the page shows them (pure).

/** The unit as written after a number box: '°' for degrees, 'mm', or '' (none). */
export const unitSymbol = (unit) => (unit === 'degrees' ? '°' : unit ?? '');

/** A number (already formatted) with its unit: "34.8 mm", "120°", "0.415"; spoken (for
 * aria-valuetext): "120 degrees". */
export function withUnit(text, unit, { spoken = false } = {}) {
  if (!unit) return `${text}`;
  if (unit === 'degrees') return spoken ? `${text} degrees` : `${text}°`;
  return `${text} ${unit}`;
}
