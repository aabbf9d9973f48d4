// Copies the built three.js modules the page imports from node_modules/three into vendor/three,
// so the installed gateway serves them without npm (the page's import map points there).
import { copyFileSync, mkdirSync, readFileSync } from 'node:fs';
import { dirname, join } from 'node:path';

const FILES = [
  'LICENSE',
  'build/three.module.js',
  'build/three.core.js',
  'examples/jsm/loaders/GLTFLoader.js',
  'examples/jsm/utils/BufferGeometryUtils.js',
  'examples/jsm/utils/SkeletonUtils.js',
  'examples/jsm/controls/OrbitControls.js',
];
const src = join('node_modules', 'three');
const version = JSON.parse(readFileSync(join(src, 'package.json'), 'utf8')).version;
for (const file of FILES) {
  const out = join('vendor', 'three', file);
  mkdirSync(dirname(out), { recursive: true });
  copyFileSync(join(src, file), out);
}
console.log(`vendored three ${version}: ${FILES.length} files into vendor/three`);
