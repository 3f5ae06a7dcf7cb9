// The JSON chunk of a binary glTF (GLB 2.0), for the provenance in asset.extras.facesynth.

const MAGIC = 0x46546c67; // 'glTF'
const JSON_CHUNK = 0x4e4f534a; // 'JSON'

/** The JSON chunk of a GLB as text. */
export function glbJsonText(buffer) {
  const view = new DataView(buffer);
  if (buffer.byteLength < 20 || view.getUint32(0, true) !== MAGIC) throw new Error('not a GLB file');
  const version = view.getUint32(4, true);
  if (version !== 2) throw new Error(`GLB version ${version}, expected 2`);
  const length = view.getUint32(12, true);
  if (view.getUint32(16, true) !== JSON_CHUNK || 20 + length > buffer.byteLength) throw new Error('GLB without a JSON chunk');
  return new TextDecoder().decode(new Uint8Array(buffer, 20, length));
}

export const glbJson = (buffer) => JSON.parse(glbJsonText(buffer));

/** `asset.extras.facesynth` of a GLB, or null when it has none. */
export function provenanceOf(buffer) {
  return glbJson(buffer)?.asset?.extras?.facesynth ?? null;
}
