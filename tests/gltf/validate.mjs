// Runs the Khronos glTF-Validator (npm gltf-validator, installed here by `npm ci`) on each file given
// and prints one JSON line per file: {"file", "numErrors", "numWarnings", "numInfos", "messages"}.
// Exit code 0 when every file was read and validated (the test reads the counts), 2 otherwise.
import { readFile } from "node:fs/promises";
import { basename } from "node:path";
import validator from "gltf-validator";

let failed = false;
for (const file of process.argv.slice(2)) {
  try {
    const data = new Uint8Array(await readFile(file));
    const report = await validator.validateBytes(data, { uri: basename(file), maxIssues: 100 });
    const { numErrors, numWarnings, numInfos, messages } = report.issues;
    console.log(JSON.stringify({ file, numErrors, numWarnings, numInfos, messages,
                                 version: report.validatorVersion, info: report.info }));
  } catch (err) {
    console.error(`${file}: ${err}`);
    failed = true;
  }
}
process.exit(failed ? 2 : 0);
