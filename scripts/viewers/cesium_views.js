// Opens a tileset in CesiumJS in headless Chromium (Debian's chromium-headless-shell or npm's, drawn
// in software by SwiftShader) and takes a screenshot of each view, nearer and nearer; prints
// one JSON object: the tileset's place on the globe and, per view, the tiles drawn, the
// errors, and the screenshots (with the tileset hidden as well, so that a test can see what it
// drew). Node modules from build/tiles-readers (scripts/bootstrap.sh).
//   node scripts/viewers/cesium_views.js http://127.0.0.1:PORT/ OUTDIR RANGES_M [GLOBE_M]
//        [CLASSES_M]
// RANGES_M: the views' distances from the tileset's middle, a JSON list of metres; GLOBE_M: a
// first picture of the globe from that far, the tileset a red dot; CLASSES_M: a last view from
// that far styled by the vertices' LiDAR classes (cesium_page.html's BY_CLASS), and the same
// view unstyled.
// The page (cesium_page.html) is at the URL's root, Cesium's build at /cesium/, the tileset at
// /tileset/ (scripts/viewers/serve.py serves them).
const fs = require("fs");
const path = require("path");
const readers = path.resolve(__dirname, "..", "..", "build", "tiles-readers", "node_modules");
const puppeteer = require(path.join(readers, "puppeteer-core"));

// Debian's chromium-headless-shell (puppeteer's "shell" mode), else the headless shell that
// scripts/bootstrap.sh unpacked from npm where there is none (build/chromium: Ubuntu), or any
// Chromium given
const SHELL = "/usr/bin/chromium-headless-shell";
const UNPACKED = path.resolve(__dirname, "..", "..", "build", "chromium");
const BROWSER = process.env.MPIRECON_CHROMIUM ? path.resolve(process.env.MPIRECON_CHROMIUM)
  : (fs.existsSync(SHELL) || !fs.existsSync(path.join(UNPACKED, "chromium")) ? SHELL
      : path.join(UNPACKED, "chromium"));
const HEADLESS_SHELL = BROWSER === SHELL || BROWSER.startsWith(UNPACKED)
  || BROWSER.endsWith("headless-shell");
// the unpacked one's NSS libraries and fonts are beside it, not on the system
const ENV = BROWSER.startsWith(UNPACKED)
  ? {...process.env, FONTCONFIG_PATH: UNPACKED,
     LD_LIBRARY_PATH: [path.join(UNPACKED, "lib"), process.env.LD_LIBRARY_PATH]
       .filter(Boolean).join(":")} : process.env;
const SECONDS = Number(process.env.MPIRECON_VIEW_SECONDS || 120);  // per view, to load

function save(file, view) {  // the view's picture (a PNG data URL) into file
  fs.writeFileSync(file, Buffer.from(view.png.split(",")[1], "base64"));
  delete view.png;
  return file;
}

async function main(url, outdir, ranges, globe, classes) {
  fs.mkdirSync(outdir, {recursive: true});
  const browser = await puppeteer.launch({
    executablePath: BROWSER, headless: HEADLESS_SHELL ? "shell" : true, env: ENV,
    protocolTimeout: 1000 * 4 * SECONDS,
    args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--ignore-gpu-blocklist", "--disable-dev-shm-usage"]});
  const failures = [];
  try {
    const page = await browser.newPage();
    page.on("pageerror", (e) => failures.push(`page: ${e.message}`));
    page.on("requestfailed", (r) => failures.push(`request ${r.url()}: ${r.failure().errorText}`));
    page.on("response", (r) => { if (r.status() >= 400) failures.push(`${r.status()} ${r.url()}`); });
    page.on("console", (m) => { if (m.type() === "error") failures.push(`console: ${m.text()}`); });
    await page.setViewport({width: 1024, height: 640});
    await page.goto(url, {waitUntil: "load", timeout: 1000 * SECONDS});
    const place = await page.evaluate(() => window.mpirecon.ready);
    const views = [];
    if (!place.error && globe) {  // where on Earth, from globe metres up (the README's)
      const seen = await page.evaluate((r, s) => window.mpirecon.tiles.globe(r, s),
                                       globe, SECONDS);
      place.globe = save(path.join(outdir, "globe.png"), seen);
    }
    if (!place.error) {
      for (const [i, range] of ranges.entries()) {
        const pitch = i === 0 ? -60 : -35;
        const started = Date.now();
        const seen = await page.evaluate((r, p, s) => window.mpirecon.tiles.view(r, p, s, true),
                                         range, pitch, SECONDS);
        seen.screenshot = save(path.join(outdir, `view-${i}.png`), seen);
        const hidden = await page.evaluate(
          (r, p, s) => window.mpirecon.tiles.view(r, p, s, false), range, pitch, SECONDS);
        seen.without = save(path.join(outdir, `view-${i}-without.png`), hidden);
        seen.seconds = (Date.now() - started) / 1000;
        views.push(seen);
      }
    }
    if (!place.error && classes) {  // by class, and the same view plain, to compare
      for (const byClass of [true, false]) {
        const seen = await page.evaluate(
          (r, s, c) => window.mpirecon.tiles.view(r, -60, s, true, c), classes, SECONDS, byClass);
        seen.screenshot = save(path.join(outdir, byClass ? "classes.png" : "plain.png"), seen);
        place[byClass ? "classes" : "plain"] = seen;
      }
    }
    console.log(JSON.stringify({...place, views, failures}));
  } finally {
    await browser.close();
  }
}

const [url, outdir, ranges, globe, classes] = process.argv.slice(2);
main(url, outdir, JSON.parse(ranges), Number(globe || 0), Number(classes || 0))
  .catch((err) => { console.error(String(err && err.stack || err)); process.exit(2); });
