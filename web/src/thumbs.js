// Preset thumbnails: each preset transferred onto the average head (exact mode, level 1),
// rendered off screen with a camera framing its feature, kept as a PNG data URL.

import { Color, PerspectiveCamera, Scene, SRGBColorSpace, Vector3, WebGLRenderer } from 'three';
import { addLights, disposeMesh, parseGlb } from './viewer.js';

// PNG rather than JPEG: the service encodes it faster (about 15 ms against 25 ms a face).
export const THUMB_OUTPUT = { level: 1, texture: { format: 'png' } };
export const thumbRequest = (preset) => ({
  features: [{ feature: preset.feature, from: { preset: preset.id }, mode: 'exact' }],
  output: THUMB_OUTPUT,
});

// Where each feature is, from the nose tip (the most forward vertex), in metres: the point
// looked at, its height in the frame, and the direction looked from (a three-quarter view).
const FRAMES = {
  eyes: { offset: [0, 0.034, -0.035], size: 0.07, from: [0.45, 0.1, 1] },
  nose: { offset: [0, 0.012, -0.02], size: 0.075, from: [0.7, 0.05, 1] },
  mouth: { offset: [0, -0.038, -0.022], size: 0.06, from: [0.45, -0.05, 1] },
  chin: { offset: [0, -0.085, -0.035], size: 0.085, from: [0.8, -0.15, 1] },
};

function noseTip(mesh) {
  const pos = mesh.geometry.attributes.position;
  const tip = new Vector3(0, 0, -Infinity);
  const v = new Vector3();
  for (let i = 0; i < pos.count; i++) {
    v.fromBufferAttribute(pos, i);
    if (Math.abs(v.x) < 0.02 && v.z > tip.z) tip.copy(v);
  }
  return mesh.localToWorld(tip);
}

export class ThumbRenderer {
  constructor(width = 120, height = 96) {
    this.canvas = document.createElement('canvas');
    this.canvas.width = width;
    this.canvas.height = height;
    this.renderer = new WebGLRenderer({ canvas: this.canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.outputColorSpace = SRGBColorSpace;
    this.renderer.setSize(width, height, false);
    this.scene = new Scene();
    this.scene.background = new Color(0x3a3f47);
    this.camera = new PerspectiveCamera(24, width / height, 0.01, 5);
    addLights(this.scene, this.camera);
  }

  /** GLB bytes of a head -> a PNG data URL framing `feature`. */
  async render(bytes, feature) {
    const mesh = await parseGlb(bytes);
    this.scene.add(mesh);
    mesh.updateMatrixWorld(true);
    const frame = FRAMES[feature];
    const target = noseTip(mesh).add(new Vector3(...frame.offset));
    const dist = frame.size / 2 / Math.tan((this.camera.fov * Math.PI) / 360);
    this.camera.position.copy(target).addScaledVector(new Vector3(...frame.from).normalize(), dist);
    this.camera.lookAt(target);
    this.renderer.render(this.scene, this.camera);
    const url = this.canvas.toDataURL('image/png');
    this.scene.remove(mesh);
    disposeMesh(mesh);
    return url;
  }

  dispose() {
    this.renderer.dispose();
    this.renderer.forceContextLoss?.();
  }
}
