// The parts of three.js that animate.html uses, bundled into one global THREE: three-ssmm.min.js.
// Rebuild (three.js r187, MIT licence in three.LICENSE): in a scratch folder holding this file,
//   npm install three@0.187.0 esbuild
//   npx esbuild three-ssmm.entry.js --bundle --minify --format=iife --global-name=THREE \
//     --legal-comments=inline --outfile=three-ssmm.min.js
// then copy it here and put the old file's header comment back on top.
export {
  AmbientLight, BoxGeometry, BufferGeometry, Color, CylinderGeometry, DirectionalLight, DoubleSide,
  Float32BufferAttribute, Group, InstancedMesh, Line, LineBasicMaterial, LineSegments, Matrix4, Mesh,
  MeshBasicMaterial, MeshLambertMaterial, PerspectiveCamera, Quaternion, Scene, SphereGeometry, Vector3,
  WebGLRenderer,
} from 'three';
export { OrbitControls } from 'three/addons/controls/OrbitControls.js';
