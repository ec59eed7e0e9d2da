// Validate one glTF/GLB file with the Khronos glTF-Validator (npm "gltf-validator").
// Usage: node validate_gltf.js FILE  -> prints the validator's JSON report on stdout.
const fs = require("fs");
const validator = require("gltf-validator");

const path = process.argv[2];
validator
  .validateBytes(new Uint8Array(fs.readFileSync(path)), { maxIssues: 100 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((error) => {
    console.error(String(error));
    process.exit(1);
  });
