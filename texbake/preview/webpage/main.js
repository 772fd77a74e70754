// texbake's baked files as three.js loads them: every KTX2 file's decoded levels (for
// comparison with texbake's reader), an environment on a mirror sphere, a normal map on
// a lit plane, a 3D texture on a small (minified) box.  The read-backs end up in
// window.texbakeResult; a failure in window.texbakeError.
import * as THREE from 'three';
import { KTX2Loader } from 'three/addons/loaders/KTX2Loader.js';

const SIZE = 128;

function renderer() {
  const r = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
  r.setPixelRatio(1);
  r.setSize(SIZE, SIZE);
  r.outputColorSpace = THREE.LinearSRGBColorSpace; // read-backs in linear values
  document.body.appendChild(r.domElement);
  return r;
}

function readPixels(r) {
  const gl = r.getContext();
  const pixels = new Uint8Array(SIZE * SIZE * 4);
  gl.readPixels(0, 0, SIZE, SIZE, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  return pixels; // bottom row first
}

// The decoded levels exactly as three.js holds them (typed-array contents).
function decodedLevels(texture) {
  return texture.mipmaps.map((m) => ({ width: m.width, height: m.height, depth: m.depth || 0,
    type: m.data.constructor.name, data: Array.from(m.data) }));
}

// A cube KTX2 becomes a 2D DataTexture in three.js (only +X would reach the GPU): its six
// faces per level, wrapped in a CompressedCubeTexture with an uncompressed format, load whole.
function cubeTexture(texture, mirror) {
  const faces = [];
  for (let f = 0; f < 6; f++) {
    faces.push({ width: texture.image.width, height: texture.image.height, mipmaps: texture.mipmaps.map((m) => {
      const n = m.data.length / 6;
      // mirror in x (+X <-> -X, columns reversed): a GL-layout cube seen through three.js's flip
      const source = mirror ? [1, 0, 2, 3, 4, 5][f] : f;
      let data = m.data.subarray(source * n, (source + 1) * n);
      if (mirror) {
        const out = new data.constructor(n);
        const channels = n / (m.width * m.height);
        for (let row = 0; row < m.height; row++) {
          for (let col = 0; col < m.width; col++) {
            for (let c = 0; c < channels; c++) {
              out[(row * m.width + col) * channels + c] = data[(row * m.width + (m.width - 1 - col)) * channels + c];
            }
          }
        }
        data = out;
      }
      return { data, width: m.width, height: m.height };
    }) });
  }
  const cube = new THREE.CompressedCubeTexture(faces, texture.format, texture.type);
  cube.minFilter = texture.mipmaps.length > 1 ? THREE.LinearMipmapLinearFilter : THREE.LinearFilter;
  cube.magFilter = THREE.LinearFilter;
  cube.generateMipmaps = false;
  cube.colorSpace = THREE.LinearSRGBColorSpace;
  cube.needsUpdate = true;
  return cube;
}

function landmarkSide(pixels) {
  // mean column of the landmark's red pixels, 0 (left) to 1 (right)
  let sum = 0, count = 0;
  for (let i = 0; i < SIZE * SIZE; i++) {
    const [r, g] = [pixels[4 * i], pixels[4 * i + 1]];
    if (r > 120 && r > 2 * g) { sum += (i % SIZE + 0.5) / SIZE; count++; }
  }
  return { red_pixels: count, red_mean_x: count ? sum / count : null };
}

function envmapRender(r, cube) {
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(40, 1, 0.1, 10);
  camera.position.set(0, 0, 3.2);
  camera.lookAt(0, 0, 0);
  scene.add(new THREE.Mesh(new THREE.SphereGeometry(1, 96, 64), new THREE.MeshBasicMaterial({ envMap: cube })));
  r.render(scene, camera);
  return landmarkSide(readPixels(r));
}

async function bump(r, url) {
  const normal = await new THREE.TextureLoader().loadAsync(url); // flipY true: row 0 at the top
  const scene = new THREE.Scene();
  const camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0.1, 10);
  camera.position.set(0, 0, 2);
  const light = new THREE.DirectionalLight(0xffffff, 2.0);
  light.position.set(1, 1, 0.6); // from the upper right
  scene.add(light);
  scene.add(new THREE.Mesh(new THREE.PlaneGeometry(2, 2),
    new THREE.MeshStandardMaterial({ color: 0xffffff, roughness: 1, metalness: 0, normalMap: normal })));
  r.render(scene, camera);
  const pixels = readPixels(r);
  // upper-right against lower-left quadrant of the central bump (rows: bottom first)
  let upperRight = 0, lowerLeft = 0, n = 0;
  for (let row = SIZE / 4; row < SIZE / 2; row++) {
    for (let col = SIZE / 4; col < SIZE / 2; col++) {
      lowerLeft += pixels[4 * (row * SIZE + col)];
      upperRight += pixels[4 * ((SIZE - 1 - row) * SIZE + (SIZE - 1 - col))];
      n++;
    }
  }
  return { upper_right: upperRight / n, lower_left: lowerLeft / n };
}

function volumeRender(r, texture, minFilter) {
  texture.minFilter = minFilter;
  texture.magFilter = THREE.LinearFilter;
  texture.wrapS = texture.wrapT = texture.wrapR = THREE.RepeatWrapping;
  texture.needsUpdate = true;
  const material = new THREE.ShaderMaterial({
    glslVersion: THREE.GLSL3,
    uniforms: { volume: { value: texture } },
    vertexShader: `out vec3 uvw; void main() { uvw = position + 0.5;
      gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0); }`,
    fragmentShader: `precision highp sampler3D; uniform sampler3D volume; in vec3 uvw; out vec4 colour;
      void main() { colour = vec4(vec3(texture(volume, uvw * 8.0).r), 1.0); }`,
  });
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(40, 1, 0.1, 100);
  camera.position.set(1.2, 1.0, 1.6);
  camera.lookAt(0, 0, 0);
  scene.add(new THREE.Mesh(new THREE.BoxGeometry(1, 1, 1), material));
  r.setClearColor(0x000000, 0); // alpha 0 where the box is not
  r.render(scene, camera);
  r.setClearColor(0x000000, 1);
  const pixels = readPixels(r);
  let sum = 0, covered = 0;
  for (let i = 0; i < SIZE * SIZE; i++) {
    if (pixels[4 * i + 3] > 0) { sum += pixels[4 * i]; covered++; }
  }
  return { mean: covered ? sum / covered : 0, covered };
}

async function main() {
  const scene = await (await fetch('scene.json')).json();
  const r = renderer();
  const loader = new KTX2Loader();
  loader.detectSupport(r);
  const result = { three: THREE.REVISION, renderer: r.getContext().getParameter(r.getContext().VERSION),
    files: {}, envmap: {}, bump: null, volume: null };
  const loaded = {};
  for (const file of scene.ktx2) {
    loaded[file] = await loader.loadAsync(file);
    result.files[file] = { class: loaded[file].constructor.name, levels: decodedLevels(loaded[file]) };
  }
  for (const cube of scene.cubes) {
    const texture = loaded[cube.file];
    // the file as three.js would use it, and as texbake's layout says to
    result.envmap[cube.file] = { layout: cube.layout,
      as_loaded: envmapRender(r, cubeTexture(texture, false)),
      unmirrored: envmapRender(r, cubeTexture(texture, cube.layout === 'gl')) };
  }
  if (scene.normal) result.bump = await bump(r, scene.normal);
  if (scene.volume) {
    const texture = loaded[scene.volume];
    result.volume = { levels: texture.mipmaps.length,
      with_mip_filter: volumeRender(r, texture, THREE.LinearMipmapLinearFilter),
      level_0_only: volumeRender(r, texture, THREE.LinearFilter) };
  }
  window.texbakeResult = result;
}

main().catch((error) => { window.texbakeError = String(error && error.stack || error); });
