// SPDX-License-Identifier: MIT
// A picture of a viewer or training-report page from headless chromium (the README's pictures):
//   node scripts/screenshot.mjs PAGE.html OUT.png [WIDTH HEIGHT [SELECTOR]]
// Waits until the page reports it is ready; fails (exit 1) when it reports errors. SELECTOR: only
// that element (e.g. '#main', the report's main panel).
import { createRequire } from 'node:module';
import { pathToFileURL } from 'node:url';

const require = createRequire(new URL('../viewer/package.json', import.meta.url));
const { chromium } = require('playwright-core');
const [page, out, width = '1200', height = '600', selector] = process.argv.slice(2);
if (!page || !out) {
  console.error('usage: node scripts/screenshot.mjs PAGE.html OUT.png [WIDTH HEIGHT [SELECTOR]]');
  process.exit(2);
}

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium',
  args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
let code = 0;
try {
  const p = await browser.newPage({ viewport: { width: Number(width), height: Number(height) } });
  await p.goto(pathToFileURL(page).href);
  const state = () => window.p3dViewer || window.p3dReport;
  await p.waitForFunction(`(${state})() && (${state})().ready`, null, { timeout: 120000 });
  const errors = await p.evaluate(`(${state})().errors`);
  if (errors.length > 0) {
    console.error(`screenshot: ${page}: the viewer reports ${JSON.stringify(errors)}`);
    code = 1;
  } else {
    await (selector ? p.locator(selector).screenshot({ path: out }) : p.screenshot({ path: out }));
    console.log(`screenshot: ${out}`);
  }
} finally {
  await browser.close();
}
process.exit(code);
