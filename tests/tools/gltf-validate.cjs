// Validates a glTF file with the Khronos glTF-Validator (npm `gltf-validator`)
// and prints its report as JSON: node gltf-validate.cjs FILE.glb
// The package is found through NODE_PATH (.ci/test installs it under
// target/npm/node_modules).
const fs = require("fs");
const validator = require("gltf-validator");
const file = process.argv[2];
validator
  .validateBytes(new Uint8Array(fs.readFileSync(file)), { maxIssues: 100 })
  .then((report) => {
    process.stdout.write(JSON.stringify(report) + "\n");
  })
  .catch((e) => {
    process.stderr.write(`${file}: ${e}\n`);
    process.exit(1);
  });
