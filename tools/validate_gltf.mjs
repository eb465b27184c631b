// Validate glTF/GLB files with the Khronos glTF validator; prints one JSON report per file.
// Usage: node tools/validate_gltf.mjs FILE...
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, { maxIssues: 100 });
  const { numErrors, numWarnings } = report.issues;
  console.log(JSON.stringify({ file, numErrors, numWarnings, messages: report.issues.messages }));
  if (numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
