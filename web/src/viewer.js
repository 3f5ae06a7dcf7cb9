// The 3D view: one head, orbit/zoom (OrbitControls), front/profile/reset, shaded or textured.
// Renders on demand only (after a change), never in a loop.

import {
  Box3,
  Color,
  DirectionalLight,
  HemisphereLight,
  MeshStandardMaterial,
  PerspectiveCamera,
  Scene,
  Spherical,
  SRGBColorSpace,
  Vector3,
  WebGLRenderer,
} from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

const FOV = 28;
const HEAD_FRAME = 0.34; // metres of head to fit in the view's height

/** Parses GLB bytes into the first mesh of its scene. */
export function parseGlb(bytes) {
  return new Promise((resolve, reject) => {
    new GLTFLoader().parse(
      bytes,
      '',
      (gltf) => {
        let mesh = null;
        gltf.scene.traverse((o) => {
          if (!mesh && o.isMesh) mesh = o;
        });
        if (mesh) resolve(mesh);
        else reject(new Error('the .glb has no mesh'));
      },
      (err) => reject(err instanceof Error ? err : new Error(String(err?.message ?? err))),
    );
  });
}

export function disposeMesh(mesh) {
  if (!mesh) return;
  mesh.geometry?.dispose();
  const mats = Array.isArray(mesh.material) ? mesh.material : [mesh.material];
  for (const m of mats) {
    m?.map?.dispose();
    m?.dispose();
  }
}

export function addLights(scene, camera) {
  scene.add(new HemisphereLight(0xffffff, 0x4a4038, 1.6));
  const key = new DirectionalLight(0xffffff, 1.8);
  key.position.set(-0.6, 0.8, 1); // follows the camera: up-left of the viewer
  camera.add(key);
  key.target.position.set(0, 0, -1);
  camera.add(key.target);
  scene.add(camera);
}

export class Viewer {
  constructor(canvas, { onRender } = {}) {
    this.canvas = canvas;
    this.onRender = onRender;
    this.renderer = new WebGLRenderer({ canvas, antialias: true });
    this.renderer.outputColorSpace = SRGBColorSpace;
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new Scene();
    this.scene.background = new Color(0x2b2f36);
    this.camera = new PerspectiveCamera(FOV, 1, 0.01, 10);
    addLights(this.scene, this.camera);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = false;
    this.controls.minDistance = 0.12;
    this.controls.maxDistance = 2.5;
    this.controls.addEventListener('change', () => this.requestRender());
    this.shadedMaterial = new MeshStandardMaterial({ color: 0xc9c2ba, roughness: 0.65, metalness: 0 });
    this.textured = true;
    this.mesh = null;
    this.texturedMaterial = null;
    this.center = new Vector3(0, 0, 0);
    this.framed = false;
    this.pending = false;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.resize();
  }

  resize() {
    const el = this.canvas.parentElement;
    const w = Math.max(1, el.clientWidth);
    const h = Math.max(1, el.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.requestRender();
  }

  /** Shows a new head (keeps the view, frames the first one). */
  setMesh(mesh) {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      if (this.mesh.material !== this.texturedMaterial) this.mesh.material = this.texturedMaterial;
      disposeMesh(this.mesh);
    }
    this.mesh = mesh;
    this.texturedMaterial = mesh.material;
    mesh.material = this.textured ? this.texturedMaterial : this.shadedMaterial;
    this.scene.add(mesh);
    if (!this.framed) {
      new Box3().setFromObject(mesh).getCenter(this.center);
      this.framed = true;
      this.resetView();
    }
    this.requestRender();
  }

  setTextured(on) {
    this.textured = on;
    if (this.mesh) this.mesh.material = on ? this.texturedMaterial : this.shadedMaterial;
    this.requestRender();
  }

  distance() {
    const d = HEAD_FRAME / 2 / Math.tan((FOV * Math.PI) / 360);
    return this.camera.aspect < 1 ? d / this.camera.aspect : d;
  }

  /** Looks at the head's centre from a direction, keeping the current zoom unless `reset`. */
  look(dir, reset = false) {
    const dist = reset ? this.distance() : this.camera.position.distanceTo(this.controls.target);
    this.controls.target.copy(this.center);
    this.camera.position.copy(this.center).addScaledVector(dir.clone().normalize(), dist);
    this.camera.up.set(0, 1, 0);
    this.camera.lookAt(this.center);
    this.controls.update();
    this.requestRender();
  }

  /** Turns the camera about the target: `azimuth` about the vertical, `polar` up or down
   * (radians; the same directions as a mouse drag), keeping the distance. */
  orbit(azimuth, polar) {
    const t = this.controls.target;
    const offset = this.camera.position.clone().sub(t);
    const s = new Spherical().setFromVector3(offset);
    s.theta += azimuth;
    s.phi = Math.min(Math.PI - 0.05, Math.max(0.05, s.phi + polar));
    offset.setFromSpherical(s);
    this.camera.position.copy(t).add(offset);
    this.camera.lookAt(t);
    this.controls.update();
    this.requestRender();
  }

  front() {
    this.look(new Vector3(0, 0, 1));
  }
  /** The subject's left side (+X). */
  profile() {
    this.look(new Vector3(1, 0, 0));
  }
  resetView() {
    this.look(new Vector3(0, 0, 1), true);
  }

  requestRender() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      const t0 = performance.now();
      this.renderer.render(this.scene, this.camera);
      this.renderMs = performance.now() - t0;
      this.onRender?.();
    });
  }
}
