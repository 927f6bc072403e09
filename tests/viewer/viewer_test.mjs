// SPDX-License-Identifier: MIT
// The viewer in a real browser (Debian's chromium, headless, driven by playwright-core):
//   node viewer_test.mjs GOOD.html SUMMARY.json BAD.html SPLIT.html SHOT_DIR
// GOOD.html: viewer of `inspect` output; SUMMARY.json: that inspect's JSON (the classes present);
// BAD.html: viewer of a folder with broken PLY files; SPLIT.html: a folder with gt_* and pred_*
// layers. Screenshots are written to SHOT_DIR.
import { createRequire } from 'node:module';
import { readFileSync, writeFileSync } from 'node:fs';
import { inflateSync } from 'node:zlib';
import { pathToFileURL } from 'node:url';

const require = createRequire(new URL('../../viewer/package.json', import.meta.url));
const { chromium } = require('playwright-core');
const [good, summaryPath, bad, split, shotDir] = process.argv.slice(2);

// Minimal PNG decoder for the screenshots (8-bit RGB/RGBA, not interlaced).
function decodePng(buf) {
  let pos = 8, width = 0, height = 0, channels = 0;
  const idat = [];
  while (pos < buf.length) {
    const len = buf.readUInt32BE(pos), type = buf.toString('ascii', pos + 4, pos + 8);
    const body = buf.subarray(pos + 8, pos + 8 + len);
    if (type === 'IHDR') {
      width = body.readUInt32BE(0); height = body.readUInt32BE(4);
      if (body[8] !== 8 || body[12] !== 0) throw new Error('unsupported PNG');
      channels = { 2: 3, 6: 4 }[body[9]];
    } else if (type === 'IDAT') idat.push(body);
    pos += 12 + len;
  }
  const raw = inflateSync(Buffer.concat(idat)), stride = width * channels;
  const out = Buffer.alloc(height * stride);
  for (let y = 0; y < height; ++y) {
    const f = raw[y * (stride + 1)], line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; ++x) {
      const a = x >= channels ? out[y * stride + x - channels] : 0, b = y > 0 ? out[(y - 1) * stride + x] : 0;
      const c = x >= channels && y > 0 ? out[(y - 1) * stride + x - channels] : 0;
      let v = line[x];
      if (f === 1) v += a; else if (f === 2) v += b; else if (f === 3) v += (a + b) >> 1;
      else if (f === 4) { const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c); v += (pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c); }
      out[y * stride + x] = v & 255;
    }
  }
  return { width, height, channels, data: out };
}
const distinctColours = (img) => {
  const s = new Set();
  for (let i = 0; i < img.data.length; i += img.channels) s.add((img.data[i] << 16) | (img.data[i + 1] << 8) | img.data[i + 2]);
  return s.size;
};
const changedFraction = (a, b) => {
  let n = 0;
  for (let i = 0; i < a.data.length; i += a.channels)
    if (a.data[i] !== b.data[i] || a.data[i + 1] !== b.data[i + 1] || a.data[i + 2] !== b.data[i + 2]) ++n;
  return n / (a.width * a.height);
};

let passed = 0, failed = 0;
function check(name, ok, detail) {
  if (ok) { ++passed; console.log(`ok   ${name}`); } else { ++failed; console.log(`FAIL ${name}: ${detail}`); }
}

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium',
  args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1000, height: 640 } });
  await page.goto(pathToFileURL(good).href);
  await page.waitForFunction(() => window.p3dViewer && window.p3dViewer.ready, null, { timeout: 60000 });
  const errors = await page.evaluate(() => window.p3dViewer.errors);
  check('good sample loads without errors', errors.length === 0, JSON.stringify(errors));
  const view = page.locator('#view canvas');
  const semantic = decodePng(await view.screenshot({ path: `${shotDir}/semantic.png` }));
  const colours = distinctColours(semantic);
  check('canvas is not blank (distinct colours)', colours >= 50, `${colours} colours`);
  await page.click('#mode-instance');
  const instance = decodePng(await view.screenshot({ path: `${shotDir}/instance.png` }));
  const changed = changedFraction(semantic, instance);
  check('switching to instance colouring changes the picture', changed > 0.01, `${(100 * changed).toFixed(2)}% pixels changed`);
  await page.click('#mode-rgb');
  const rgb = decodePng(await view.screenshot({ path: `${shotDir}/rgb.png` }));
  check('rgb colouring differs from instance colouring', changedFraction(rgb, instance) > 0.01, 'no change');
  const legend = await page.$$eval('#legend .legend-row', (rows) => rows.map((r) => Number(r.dataset.classId)));
  const expected = Object.keys(JSON.parse(readFileSync(summaryPath, 'utf8')).surface_semantic_counts).map(Number).sort((a, b) => a - b);
  check('legend lists exactly the classes present', JSON.stringify(legend) === JSON.stringify(expected), `legend ${legend} vs ${expected}`);
  const legendText = await page.textContent('#legend');
  check('legend names the classes', legendText.includes('wall') && legendText.includes('floor'), legendText);
  await page.click('#mode-instance');
  const rows = page.locator('#instances .instance-row');
  check('instance list is filled', (await rows.count()) >= 2, `${await rows.count()} rows`);
  await rows.first().click();
  const highlighted = decodePng(await view.screenshot({ path: `${shotDir}/highlight.png` }));
  check('clicking an instance highlights it', changedFraction(instance, highlighted) > 0.01, 'no change');
  check('input image shown picture-in-picture', await page.isVisible('#pip'), 'hidden');
  // Orbit with the mouse: the view must change.
  const box = await view.boundingBox();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 40, { steps: 5 });
  await page.mouse.up();
  const orbited = decodePng(await view.screenshot());
  check('dragging orbits the camera', changedFraction(highlighted, orbited) > 0.05, 'no change');

  const badPage = await browser.newPage({ viewport: { width: 1000, height: 640 } });
  await badPage.goto(pathToFileURL(bad).href);
  await badPage.waitForFunction(() => window.p3dViewer && window.p3dViewer.ready, null, { timeout: 60000 });
  const badErrors = await badPage.evaluate(() => window.p3dViewer.errors);
  const shownErrors = await badPage.isVisible('#errors') ? await badPage.textContent('#errors') : '';
  check('bad PLY files are reported in the page', badErrors.length >= 2 && shownErrors.includes('nan_positions') && shownErrors.includes('wrong_count'),
        JSON.stringify(badErrors));
  const badShot = decodePng(await badPage.screenshot({ path: `${shotDir}/bad.png` }));
  check('bad page is not blank', distinctColours(badShot) >= 10, 'blank');

  const splitPage = await browser.newPage({ viewport: { width: 1000, height: 640 } });
  await splitPage.goto(pathToFileURL(split).href);
  await splitPage.waitForFunction(() => window.p3dViewer && window.p3dViewer.ready, null, { timeout: 60000 });
  check('gt and pred layers are shown side by side', await splitPage.evaluate(() => window.p3dViewer.sideBySide), 'not split');
  const both = decodePng(await splitPage.locator('#view canvas').screenshot({ path: `${shotDir}/split.png` }));
  const half = (img, right) => {
    const w = img.width / 2, out = { width: w, height: img.height, channels: img.channels, data: Buffer.alloc(w * img.height * img.channels) };
    for (let y = 0; y < img.height; ++y)
      img.data.copy(out.data, y * w * img.channels, (y * img.width + (right ? w : 0)) * img.channels, (y * img.width + (right ? 2 * w : w)) * img.channels);
    return out;
  };
  check('both halves of the split view show geometry', distinctColours(half(both, false)) >= 20 && distinctColours(half(both, true)) >= 20,
        `${distinctColours(half(both, false))} | ${distinctColours(half(both, true))} colours`);
} finally {
  await browser.close();
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed ? 1 : 0);
