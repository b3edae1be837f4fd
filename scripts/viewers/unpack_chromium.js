// Unpacks the headless Chromium that the npm package @sparticuz/chromium ships (brotli files in
// its bin/) into OUTDIR, for machines with no Chromium package (Ubuntu's is a snap): OUTDIR/chromium,
// SwiftShader's libraries beside it (WebGL in software), and OUTDIR/lib with the NSS libraries it
// links (run it with LD_LIBRARY_PATH=OUTDIR/lib: cesium_views.js does). Needs glibc 2.25 on x86_64.
//   node scripts/viewers/unpack_chromium.js PACKAGE_BIN_DIR OUTDIR
// The .tar files are left in OUTDIR for scripts/bootstrap.sh to extract with tar.
const fs = require("fs");
const path = require("path");
const zlib = require("zlib");

const [bin, out] = process.argv.slice(2);
fs.mkdirSync(out, {recursive: true});
for (const name of ["chromium", "swiftshader.tar", "al2023.tar", "fonts.tar"]) {
  const packed = path.join(bin, `${name}.br`);
  fs.writeFileSync(path.join(out, name), zlib.brotliDecompressSync(fs.readFileSync(packed)));
}
fs.chmodSync(path.join(out, "chromium"), 0o755);
