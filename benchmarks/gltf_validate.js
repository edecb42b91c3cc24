// Validate glTF files with the Khronos glTF-Validator (npm package "gltf-validator").
// Usage: node benchmarks/gltf_validate.js FILE.glb [...]
// Prints one JSON line per file: {"file", "errors", "warnings", "infos", "hints", "messages": [...]}
// The validator is looked up in $GLTF_VALIDATOR_DIR, else in .cache/node/node_modules (see .ci/setup.sh).
"use strict";
const fs = require("fs");
const path = require("path");

function findValidator() {
  const dirs = [process.env.GLTF_VALIDATOR_DIR,
                path.join(__dirname, "..", ".cache", "node", "node_modules", "gltf-validator")].filter(Boolean);
  for (const d of dirs) {
    if (fs.existsSync(path.join(d, "package.json"))) return require(d);
  }
  return require("gltf-validator");
}

async function main() {
  const validator = findValidator();
  const files = process.argv.slice(2);
  if (!files.length) {
    console.error("usage: node gltf_validate.js FILE.glb [...]");
    process.exit(2);
  }
  let bad = 0;
  for (const f of files) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(f)), {uri: path.basename(f), maxIssues: 200});
    const i = report.issues;
    const messages = i.messages.map((m) => ({code: m.code, severity: m.severity, message: m.message, pointer: m.pointer}));
    console.log(JSON.stringify({file: f, validatorVersion: report.validatorVersion, errors: i.numErrors,
                                warnings: i.numWarnings, infos: i.numInfos, hints: i.numHints, messages}));
    if (i.numErrors || i.numWarnings) bad += 1;
  }
  process.exit(bad ? 1 : 0);
}

main().catch((e) => { console.error(String(e && e.stack || e)); process.exit(3); });
