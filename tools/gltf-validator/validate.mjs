// Validates glTF files with the Khronos glTF validator (npm `gltf-validator`):
// node validate.mjs FILE... prints one JSON line per file (its issue counts and
// messages) and exits 1 when any file has an error or a warning.
import { readFileSync } from 'node:fs';
import validator from 'gltf-validator';

let failed = false;
for (const file of process.argv.slice(2)) {
  const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), { uri: file, maxIssues: 100 });
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  console.log(JSON.stringify({ file, validator: report.validatorVersion, numErrors, numWarnings, numInfos, numHints, messages }));
  failed ||= numErrors > 0 || numWarnings > 0;
}
process.exit(failed ? 1 : 0);
