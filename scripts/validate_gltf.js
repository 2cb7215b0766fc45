// Validates glTF files with the Khronos glTF validator (npm `gltf-validator`) and prints one
// JSON line per file: {file, errors, warnings, infos, messages}. Exit status 1 when any file
// has an error. The module is found through NODE_PATH (CI installs it in .ci-node).
//
//   NODE_PATH=.ci-node/node_modules node scripts/validate_gltf.js motion.glb ...
const fs = require("fs");
const validator = require("gltf-validator");

async function main() {
  let failed = false;
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      maxIssues: 50,
    });
    const issues = report.issues;
    console.log(JSON.stringify({
      file,
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      messages: issues.messages.map((m) => `${m.severity}:${m.code}:${m.pointer || ""}:${m.message}`),
    }));
    failed = failed || issues.numErrors > 0;
  }
  process.exit(failed ? 1 : 0);
}

main().catch((e) => {
  console.error(e);
  process.exit(2);
});
