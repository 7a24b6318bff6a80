// Drives the live page of `styledem watch --serve` in headless Chromium
// (Debian's `chromium`, through puppeteer-core from npm): waits for the
// hillshade and the 3D view, drags `strokes` brush strokes over the
// hillshade (waiting for each one's rebuild to reach the page), and prints
// one JSON line of what it saw. Run by tests/browser.rs and benches/page.rs.
//
//   node page-test.cjs URL [--view EXPORT] [--strokes N] [--screenshot PNG]
//
// PUPPETEER: the puppeteer-core package directory; CHROMIUM: the browser.
'use strict';

const puppeteer = require(process.env.PUPPETEER);

const args = process.argv.slice(2);
const url = args[0];
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const strokes = Number(opt('--strokes', '1'));
const screenshot = opt('--screenshot', null);
const viewName = opt('--view', null);

(async () => {
  const browser = await puppeteer.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'],
  });
  try {
    const page = await browser.newPage();
    const logs = [];
    page.on('console', (m) => logs.push(m.text()));
    page.on('pageerror', (e) => logs.push(String(e)));
    await page.setViewport({ width: 1480, height: 600 });
    await page.goto(url);
    await page.waitForFunction(() => window.styledem.ready && window.styledem.glReady, { timeout: 120000 });
    if (viewName) {
      const updates = await page.evaluate(() => window.styledem.imageUpdates);
      await page.select('#view', viewName);
      await page.waitForFunction((u) => window.styledem.imageUpdates > u, { timeout: 120000 }, updates);
    }
    const snap = () => page.evaluate(() => {
      const gl = document.getElementById('gl');
      // The 3D canvas, read back: how many distinct colours it shows.
      const c = document.createElement('canvas');
      c.width = gl.width; c.height = gl.height;
      const x = c.getContext('2d');
      x.drawImage(gl, 0, 0);
      const px = x.getImageData(0, 0, c.width, c.height).data;
      const colours = new Set();
      for (let i = 0; i < px.length; i += 4 * 37) colours.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
      return {
        version: window.styledem.version,
        updates: window.styledem.imageUpdates,
        digest: window.styledem.imageDigest,
        hill: document.getElementById('hill').toDataURL(),
        gl_colours: colours.size,
        status: document.getElementById('status').textContent,
        node: document.getElementById('node').value,
      };
    });
    const before = await snap();
    const box = await (await page.$('#overlay')).boundingBox();
    const times = [], eventTimes = [], pageTimes = [];
    for (let s = 0; s < strokes; s++) {
      const updates = await page.evaluate(() => window.styledem.imageUpdates);
      // A short drag in the north-east quarter (free of the example graphs'
      // strokes), each reaching ground no earlier one painted: a stroke
      // inside painted ground changes nothing, so no new image comes.
      const x0 = box.x + box.width * (0.5 + 0.08 * (s % 5)), y0 = box.y + box.height * (0.04 + 0.1 * Math.floor(s / 5));
      await page.mouse.move(x0, y0);
      await page.mouse.down();
      for (let i = 1; i <= 8; i++) await page.mouse.move(x0 + box.width * 0.012 * i, y0 + box.height * 0.008 * i);
      await page.mouse.up();
      try {
        await page.waitForFunction((u) => window.styledem.imageUpdates > u || window.styledem.lastError,
          { timeout: 120000, polling: 5 }, updates);
      } catch (e) {
        throw new Error(`stroke ${s + 1} of ${strokes}: no new image (${e.message}); page log: ${logs.join(' | ')}; `
          + `status: ${await page.evaluate(() => document.getElementById('status').textContent)}`);
      }
      // From the stroke's end (pointer up) to the rebuild's event, and to
      // its new image on the page.
      const [total, event] = await page.evaluate(() => [window.styledem.lastImageAt - window.styledem.strokeSentAt,
        window.styledem.lastEventAt - window.styledem.strokeSentAt]);
      times.push(total);
      eventTimes.push(event);
      pageTimes.push(await page.evaluate(() => window.styledem.timing));
    }
    const after = await snap();
    if (screenshot) await page.screenshot({ path: screenshot });
    const lastError = await page.evaluate(() => window.styledem.lastError);
    console.log(JSON.stringify({
      before: { ...before, hill: undefined },
      after: { ...after, hill: undefined },
      hill_changed: before.hill !== after.hill,
      stroke_to_image_ms: times,
      stroke_to_event_ms: eventTimes,
      page_ms: pageTimes,
      last_error: lastError,
      logs,
    }));
  } finally {
    await browser.close();
  }
})().catch((e) => {
  console.error(e);
  process.exit(1);
});
