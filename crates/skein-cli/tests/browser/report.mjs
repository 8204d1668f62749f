// Loads a skein report.html from disk in headless Chromium with the network off and checks
// that it works as a reader would use it. Run by crates/skein-cli/tests/report.rs.
//
//   SKEIN_CHROMIUM=/path/to/chromium node report.mjs REPORT.html SCREENSHOT_PREFIX [--figures N]
//
// Nothing waits on the clock: the page says when the replay has drawn its first frame
// (window.skeinReady, <html data-ready>), and window.skeinReplay.drawn() which sample the
// canvas last showed, so each check waits for the frame it needs (with a generous timeout).
//
// Fails (exit 1, with every failure listed) when: the page requests anything but its own file
// (or blob:/data: URLs made from it), logs a console error or throws; the replay does not
// start; the canvas is blank; moving the time slider does not move the agents on screen;
// playing does not advance time; clicking an agent shows no information; fewer than N figures
// are inline. Keeps SCREENSHOT_PREFIX-page.png and SCREENSHOT_PREFIX-replay.png.
import { chromium } from 'playwright-core';
import path from 'node:path';
import { pathToFileURL } from 'node:url';

const [file, shots, ...rest] = process.argv.slice(2);
if (!file || !shots) {
  console.error('usage: node report.mjs REPORT.html SCREENSHOT_PREFIX [--figures N]');
  process.exit(2);
}
const figuresWanted = rest[0] === '--figures' ? Number(rest[1]) : 0;
const failures = [];
const fail = (m) => { failures.push(m); console.error('FAIL ' + m); };
const url = pathToFileURL(path.resolve(file)).href;

const executablePath = process.env.SKEIN_CHROMIUM;
if (!executablePath) {
  console.error('report.mjs: set SKEIN_CHROMIUM to the Chromium executable (tests/report.rs finds it on PATH)');
  process.exit(2);
}
const browser = await chromium.launch({
  executablePath,
  // Software WebGL (no GPU on CI), and none of Chromium's own background connections.
  args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-background-networking',
    '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic'],
});
try {
  const context = await browser.newContext({ offline: true, viewport: { width: 1280, height: 900 } });
  const external = [];
  // Every request is seen here; anything not the file itself or made from it is refused.
  await context.route('**/*', (route) => {
    const u = route.request().url();
    if (u === url || u.startsWith('blob:') || u.startsWith('data:')) return route.continue();
    external.push(u);
    return route.abort();
  });
  const page = await context.newPage();
  const errors = [];
  page.on('console', (m) => { if (m.type() === 'error') errors.push('console: ' + m.text()); });
  page.on('pageerror', (e) => errors.push('page error: ' + e.message));
  page.on('requestfailed', (r) => { if (!external.includes(r.url())) errors.push('request failed: ' + r.url()); });

  await page.goto(url, { waitUntil: 'load', timeout: 120_000 });
  // The page's own ready signal: set once the first frame is drawn, or to "error".
  await page.waitForFunction(() => document.documentElement.dataset.ready, null, { timeout: 180_000 }).catch(() => {});
  const ready = (await page.evaluate(() => document.documentElement.dataset.ready)) === 'yes';
  if (!ready) fail('the replay did not start: ' + (await page.textContent('#status').catch(() => '?')));
  if (ready) {
    const info = await page.evaluate(() => ({ samples: window.skeinReplay.samples, agents: window.skeinReplay.agents }));
    console.log(`replay: ${info.agents} agents, ${info.samples} samples`);

    // Non-blank canvas: pixels that are not the background colour.
    const pixels = () => page.evaluate(() => {
      const c = document.querySelector('#stage canvas');
      const o = document.createElement('canvas');
      o.width = c.width; o.height = c.height;
      const g = o.getContext('2d');
      g.drawImage(c, 0, 0);
      const d = g.getImageData(0, 0, o.width, o.height).data;
      let ink = 0;
      const sig = [];
      for (let i = 0; i < d.length; i += 4) {
        const off = Math.abs(d[i] - 247) + Math.abs(d[i + 1] - 248) + Math.abs(d[i + 2] - 250) > 24;
        ink += off;
        if ((i / 4) % 97 === 0) sig.push(d[i], d[i + 1], d[i + 2]);
      }
      return { ink, total: d.length / 4, sig };
    });
    const before = await pixels();
    console.log(`canvas: ${before.ink} of ${before.total} pixels drawn`);
    if (before.ink < 0.005 * before.total) fail(`the canvas is blank (${before.ink} of ${before.total} pixels drawn)`);

    // The slider moves the agents: screen positions and pixels change.
    const at0 = await page.evaluate(() => window.skeinReplay.screenPositions());
    const mid = Math.floor(info.samples / 2);
    await page.locator('#slider').fill(String(mid));
    // The next frame drawn after the slider moved shows sample `mid`.
    await page.waitForFunction((k) => window.skeinReplay.drawn().sample === k, mid, { timeout: 60_000 }).catch(() => {});
    const shownMid = await page.evaluate(() => window.skeinReplay.drawn().sample);
    if (shownMid !== mid) fail(`the slider at ${mid} shows sample ${shownMid} (no frame of it drawn in 60 s)`);
    const atMid = await page.evaluate(() => window.skeinReplay.screenPositions());
    const moved = at0.reduce((m, p, i) => Math.max(m, Math.hypot(p[0] - atMid[i][0], p[1] - atMid[i][1])), 0);
    console.log(`slider 0 → ${mid}: agents moved up to ${moved.toFixed(1)} px on screen`);
    if (!(moved > 2)) fail(`moving the slider did not move the agents on screen (${moved} px)`);
    const after = await pixels();
    const changed = before.sig.reduce((n, v, i) => n + (v !== after.sig[i]), 0);
    if (changed === 0) fail('moving the slider changed no pixel');
    await page.locator('#viewer').screenshot({ path: `${shots}-replay.png` });

    // Playing advances the shown sample.
    await page.locator('#slider').fill('0');
    await page.waitForFunction(() => window.skeinReplay.drawn().sample === 0, null, { timeout: 60_000 }).catch(() => {});
    if ((await page.evaluate(() => window.skeinReplay.drawn().sample)) !== 0) fail('the slider at 0 drew no frame of sample 0 in 60 s');
    await page.click('#play');
    // Software WebGL on a loaded machine may draw a large swarm slowly: wait for progress.
    const t0 = Date.now();
    await page.waitForFunction(() => window.skeinReplay.drawn().sample > 0, null, { timeout: 60_000 }).catch(() => {});
    await page.click('#play');
    const played = await page.evaluate(() => window.skeinReplay.drawn().sample);
    console.log(`played: at sample ${played} after ${Date.now() - t0} ms`);
    if (!(played > 0)) fail('play did not advance the replay in 60 s');

    // A click on an agent shows its nearest neighbour and tracking error.
    // An agent drawn where the canvas itself takes the click (not under the legend).
    const inside = await page.evaluate(() => {
      const c = document.querySelector('#stage canvas');
      return window.skeinReplay.screenPositions().find((p) => document.elementFromPoint(p[0], p[1]) === c);
    });
    if (!inside) fail('no agent is on screen to click');
    else {
      await page.mouse.click(inside[0], inside[1]);
      await page.waitForFunction(() => !document.getElementById('info').hidden, null, { timeout: 30_000 }).catch(() => {});
      const text = (await page.locator('#info').isVisible()) ? await page.textContent('#info') : '';
      console.log('click: ' + text.replace(/\s+/g, ' ').trim());
      if (!/UAV \d+.*nearest neighbour.*tracking error/.test(text)) fail('clicking an agent showed no nearest neighbour and tracking error');
    }
  }

  const figures = await page.locator('figure svg').count();
  console.log(`figures inline: ${figures}`);
  if (figures < figuresWanted) fail(`${figures} figures inline, expected ${figuresWanted}`);
  await page.screenshot({ path: `${shots}-page.png`, fullPage: true });
  if (external.length) fail('the page requested ' + external.join(', '));
  for (const e of errors) fail(e);
} finally {
  await browser.close();
}
if (failures.length) {
  console.error(`${failures.length} failure(s)`);
  process.exit(1);
}
console.log(`ok: ${file}; screenshots ${shots}-page.png, ${shots}-replay.png`);
