// SPDX-License-Identifier: MIT
// The training report in a real browser (Debian's chromium, headless, driven by playwright-core):
//   node report_test.mjs GOOD.html LOSSES.csv VALIDATION.jsonl BAD.html BAD_LINE SHOT_DIR
// GOOD.html: `panoptic3d report` of a run folder made by a short training; LOSSES.csv and
// VALIDATION.jsonl: that folder's logs; BAD.html: the report of a copy with a damaged CSV row at
// line BAD_LINE.
import { createRequire } from 'node:module';
import { readFileSync } from 'node:fs';
import { pathToFileURL } from 'node:url';

const require = createRequire(new URL('../../viewer/package.json', import.meta.url));
const { chromium } = require('playwright-core');
const [good, lossesPath, validationPath, bad, badLine, shotDir] = process.argv.slice(2);

let passed = 0, failed = 0;
function check(name, ok, detail) {
  if (ok) { ++passed; console.log(`ok   ${name}`); } else { ++failed; console.log(`FAIL ${name}: ${detail}`); }
}

// The logs as the trainer wrote them.
const lines = readFileSync(lossesPath, 'utf8').trim().split('\n');
const columns = lines[0].split(',');
const rows = lines.slice(1).map((l) => l.split(',').map(Number));
const lossColumns = columns.filter((c) => !['iteration', 'lr', 'seconds_per_iteration'].includes(c));
const validation = readFileSync(validationPath, 'utf8').trim().split('\n').map((l) => JSON.parse(l));
const validationKeys = new Set();
const flatten = (o, prefix) => {
  for (const [k, v] of Object.entries(o)) {
    const key = prefix ? `${prefix}.${k}` : k;
    if (typeof v === 'number' && key !== 'iteration') validationKeys.add(key);
    else if (v && typeof v === 'object' && !Array.isArray(v)) flatten(v, key);
  }
};
validation.forEach((r) => flatten(r, ''));

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium',
  args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1200, height: 900 } });
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  await page.goto(pathToFileURL(good).href);
  await page.waitForFunction(() => window.p3dReport && window.p3dReport.ready, null, { timeout: 60000 });
  const errors = await page.evaluate(() => window.p3dReport.errors);
  check('report loads without errors', errors.length === 0 && pageErrors.length === 0, JSON.stringify([errors, pageErrors]));
  check('the run has logged rows and validation rows', rows.length >= 2 && validation.length >= 2, `${rows.length} ${validation.length}`);

  const charts = await page.evaluate(() => Object.fromEntries(Object.entries(window.p3dReport.charts).map(
    ([id, c]) => [id, { kind: c.kind, keys: c.keys, data: c.uplot.data.map((a) => Array.from(a)) }])));
  for (const c of lossColumns) {
    const ch = charts['loss-' + c];
    check(`one series for loss column ${c}`, ch && ch.keys.length === 1 && ch.keys[0] === c, JSON.stringify(ch && ch.keys));
    if (!ch) continue;
    const j = columns.indexOf(c), it = columns.indexOf('iteration');
    const xs = rows.map((r) => r[it]), ys = rows.map((r) => r[j]);
    const same = ch.data[0].length === xs.length && xs.every((x, i) => ch.data[0][i] === x) &&
                 ys.every((y, i) => Math.abs(ch.data[1][i] - y) <= 1e-12 * Math.max(1, Math.abs(y)));
    check(`plotted ${c} equals the CSV`, same, JSON.stringify([ch.data, xs, ys]).slice(0, 400));
  }
  const lossCharts = Object.values(charts).filter((c) => c.kind === 'loss').length;
  check('no loss chart beyond the CSV columns', lossCharts === lossColumns.length, `${lossCharts} vs ${lossColumns.length}`);
  for (const k of validationKeys) {
    const ch = charts['validation-' + k];
    const xs = validation.filter((r) => typeof r[k] === 'number').map((r) => r.iteration);
    check(`one series for validation key ${k}`, ch && ch.keys.length === 1 && ch.data[0].length === xs.length,
          JSON.stringify(ch && ch.keys));
  }
  const lr = charts['schedule-lr'];
  check('the learning rate is plotted', lr && lr.data[1].length === rows.length, JSON.stringify(lr && lr.data));
  check('the main panel has the total loss', charts['main-total'] !== undefined, Object.keys(charts).join(' '));

  // Smoothing changes the plotted losses; back to 0 gives the CSV again.
  await page.locator('#smoothing').fill('0.9');
  const smoothed = await page.evaluate(() => Array.from(window.p3dReport.charts['loss-total'].uplot.data[1]));
  const it = columns.indexOf('total');
  check('smoothing changes the curve', smoothed.some((v, i) => Math.abs(v - rows[i][it]) > 1e-9), JSON.stringify(smoothed));
  await page.locator('#smoothing').fill('0');
  await page.locator('#log-scale').check();
  const logScale = await page.evaluate(() => window.p3dReport.charts['loss-total'].uplot.scales.y.distr);
  check('log scale switches the loss axes', logScale === 3, String(logScale));
  const cmd = await page.locator('#runs pre.command').first().textContent();
  check('the command is shown', cmd.includes('train --stage 3d'), cmd);
  await page.locator('#main').screenshot({ path: `${shotDir}/main.png` });

  // A damaged CSV row: named in the page by its line, the other rows still plotted.
  const badPage = await browser.newPage({ viewport: { width: 1200, height: 900 } });
  await badPage.goto(pathToFileURL(bad).href);
  await badPage.waitForFunction(() => window.p3dReport && window.p3dReport.ready, null, { timeout: 60000 });
  const badErrors = await badPage.evaluate(() => window.p3dReport.errors);
  const shown = await badPage.locator('#errors').textContent();
  check('the damaged row is reported naming its line', badErrors.length === 1 && badErrors[0].includes(`losses.csv line ${badLine}`) &&
        shown.includes(`line ${badLine}`), JSON.stringify(badErrors));
  const badTotal = await badPage.evaluate(() => window.p3dReport.charts['loss-total'].uplot.data[0].length);
  check('the other rows are plotted', badTotal === rows.length - 1, `${badTotal} vs ${rows.length} - 1`);
} finally {
  await browser.close();
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 ? 0 : 1);
