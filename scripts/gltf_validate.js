// Validates .glb files with the Khronos glTF validator (installed by scripts/bootstrap.sh into
// build/gltf-validator) and prints one JSON line per file: its error, warning and info counts
// and the first messages. Exit status 0 when no file has an error, 1 otherwise.
//   node scripts/gltf_validate.js MESH.glb [...]
const fs = require("fs");
const path = require("path");
const validator = require(path.resolve(__dirname, "..", "build", "gltf-validator",
                                       "node_modules", "gltf-validator"));

async function main(files) {
  let failed = false;
  for (const file of files) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)),
                                                 {maxIssues: 100});
    const issues = report.issues;
    failed = failed || issues.numErrors > 0;
    console.log(JSON.stringify({file, errors: issues.numErrors, warnings: issues.numWarnings,
                                infos: issues.numInfos, messages: issues.messages.slice(0, 20)}));
  }
  process.exit(failed ? 1 : 0);
}

main(process.argv.slice(2)).catch((err) => { console.error(String(err)); process.exit(2); });
