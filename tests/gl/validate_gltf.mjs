// Validate a glTF/GLB file with the Khronos glTF-Validator (npm gltf-validator) and print its
// report as JSON on stdout. Usage: node validate_gltf.mjs FILE.glb
// Resolved from viewer/node_modules, where the viewer's lockfile installs it.
import { readFile } from "node:fs/promises";
import { createRequire } from "node:module";
import path from "node:path";
import { fileURLToPath } from "node:url";

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, "..", "..", "viewer", "package.json"));
const validator = require("gltf-validator");

const file = process.argv[2];
const data = new Uint8Array(await readFile(file));
const report = await validator.validateBytes(data, { maxIssues: 200 });
process.stdout.write(JSON.stringify(report));
