// Open a texbake web page in the system Chromium (headless, WebGL2 through SwiftShader)
// and print the page's read-backs (window.texbakeResult) as JSON on stdout.
// Usage: node drive.mjs URL [CHROMIUM]
import puppeteer from 'puppeteer-core';

const [url, executablePath = '/usr/bin/chromium'] = process.argv.slice(2);
const browser = await puppeteer.launch({
  executablePath,
  headless: true,
  args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run',
    '--disable-quic', '--disable-dev-shm-usage'],
});
try {
  const page = await browser.newPage();
  const messages = [];
  page.on('console', (message) => messages.push(`${message.type()}: ${message.text()}`));
  page.on('pageerror', (error) => messages.push(`pageerror: ${error.message}`));
  await page.goto(url, { waitUntil: 'load' });
  await page.waitForFunction(() => window.texbakeResult || window.texbakeError, { timeout: 60000 });
  const { result, error } = await page.evaluate(() => ({ result: window.texbakeResult, error: window.texbakeError }));
  process.stdout.write(JSON.stringify({ result: result || null, error: error || null, console: messages }));
} finally {
  await browser.close();
}
