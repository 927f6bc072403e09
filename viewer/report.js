// SPDX-License-Identifier: MIT
// The training report page (`panoptic3d report`): curves of losses.csv and validation.jsonl of one
// or more run folders, drawn with uPlot (embedded). State for tests: window.p3dReport.
(() => {
  const data = JSON.parse(document.getElementById('p3d-data').textContent);
  const state = { ready: false, errors: [], charts: {}, series: [] };
  window.p3dReport = state;
  const palette = ['#1f77b4', '#d62728', '#2ca02c', '#ff7f0e', '#9467bd', '#8c564b', '#e377c2', '#17becf', '#7f7f7f', '#bcbd22'];
  const multi = data.runs.length > 1;
  document.getElementById('title').textContent = data.title;

  // Every error the reader found in the files (damaged rows are skipped, named by line).
  for (const run of data.runs) for (const e of run.errors) state.errors.push(e);
  if (state.errors.length > 0) {
    const box = document.getElementById('errors');
    box.hidden = false;
    for (const e of state.errors) {
      const d = document.createElement('div');
      d.className = 'error';
      d.textContent = e;
      box.appendChild(d);
    }
  }

  // Raw series: one per (run, loss column) and (run, validation key), x = iteration.
  const skipColumns = new Set(['iteration', 'lr', 'seconds_per_iteration']);
  const add = (kind, key, run, x, y) => {
    const s = { kind, key, run: run.name, x, y };
    state.series.push(s);
    return s;
  };
  const keysOf = (kind) => [...new Set(state.series.filter((s) => s.kind === kind).map((s) => s.key))];
  for (const run of data.runs) {
    const iter = run.columns.indexOf('iteration');
    run.columns.forEach((c, j) => {
      if (iter < 0 || j === iter) return;
      const kind = skipColumns.has(c) ? 'schedule' : 'loss';
      add(kind, c, run, run.rows.map((r) => r[iter]), run.rows.map((r) => r[j]));
    });
    const vkeys = [];
    for (const row of run.validation) for (const k of Object.keys(row)) if (k !== 'iteration' && !vkeys.includes(k)) vkeys.push(k);
    for (const k of vkeys) {
      const rows = run.validation.filter((r) => typeof r[k] === 'number' && typeof r.iteration === 'number');
      if (rows.length > 0) add('validation', k, run, rows.map((r) => r.iteration), rows.map((r) => r[k]));
    }
  }

  // TensorBoard's smoothing: a debiased exponential moving average.
  const smooth = (y, a) => {
    if (a <= 0) return y.slice();
    let m = 0, w = 0;
    return y.map((v) => {
      if (v === null || !Number.isFinite(v)) return v;
      m = a * m + (1 - a) * v;
      w = a * w + (1 - a);
      return m / w;
    });
  };
  const width = () => Math.max(300, Math.min(560, Math.floor((document.body.clientWidth - 100) / 2)));

  // One chart: its series aligned on the union of their iterations (uPlot.join), gaps spanned.
  const chart = (id, parent, title, series, opts) => {
    const el = document.createElement('div');
    el.className = 'chart';
    el.id = 'chart-' + id;
    parent.appendChild(el);
    const log = opts.log === true;
    const a = opts.smoothing || 0;
    const tables = series.map((s) => [s.x, smooth(s.y, a).map((v) => (log && !(v > 0) ? null : v))]);
    const aligned = series.length === 1 ? tables[0] : uPlot.join(tables);
    const u = new uPlot({
      title,
      width: width(),
      height: opts.height || 220,
      scales: { x: { time: false }, y: log ? { distr: 3 } : {} },
      series: [{ label: 'iteration' }, ...series.map((s, i) => ({
        label: opts.label(s), stroke: palette[i % palette.length], width: 1.5, spanGaps: true,
        points: { show: s.x.length < 60 },
      }))],
      axes: [{ label: 'iteration' }, {}],
    }, aligned, el);
    state.charts[id] = { title, kind: opts.kind, keys: series.map((s) => s.key), runs: series.map((s) => s.run), uplot: u };
    return u;
  };

  const byRun = (s) => (multi ? s.run : s.key);
  const render = () => {
    const log = document.getElementById('log-scale').checked;
    const smoothing = Number(document.getElementById('smoothing').value);
    document.getElementById('smoothing-value').textContent = smoothing.toFixed(2);
    for (const c of Object.values(state.charts)) c.uplot.destroy();
    state.charts = {};
    for (const id of ['main-charts', 'loss-charts', 'validation-charts', 'schedule-charts'])
      document.getElementById(id).replaceChildren();
    const of = (kind, key) => state.series.filter((s) => s.kind === kind && s.key === key);

    // Main panel: the total loss and the headline validation metrics present.
    const main = document.getElementById('main-charts');
    if (of('loss', 'total').length > 0)
      chart('main-total', main, 'total loss', of('loss', 'total'), { kind: 'main', log, smoothing, label: byRun, height: 260 });
    const headline = ['prq', 'prq_things', 'prq_stuff', 'depth_abs_rel', 'mask_ap50'].filter((k) => of('validation', k).length > 0);
    const heads = headline.flatMap((k) => of('validation', k));
    if (heads.length > 0)
      chart('main-validation', main, 'validation: ' + headline.join(', '), heads,
            { kind: 'main', label: (s) => (multi ? s.run + ' ' : '') + s.key, height: 260 });

    for (const k of keysOf('loss'))
      chart('loss-' + k, document.getElementById('loss-charts'), k, of('loss', k), { kind: 'loss', log, smoothing, label: byRun });
    for (const k of keysOf('validation'))
      chart('validation-' + k, document.getElementById('validation-charts'), k, of('validation', k), { kind: 'validation', label: byRun });
    for (const k of keysOf('schedule'))
      chart('schedule-' + k, document.getElementById('schedule-charts'), k === 'lr' ? 'learning rate' : k, of('schedule', k),
            { kind: 'schedule', log: k === 'lr' && log, label: byRun });
  };

  // The runs: folder, commands, config.
  const runs = document.getElementById('runs');
  for (const run of data.runs) {
    const d = document.createElement('div');
    d.className = 'run';
    const h = document.createElement('h3');
    h.textContent = run.name + ' (' + run.path + ')';
    d.appendChild(h);
    const cmd = document.createElement('pre');
    cmd.className = 'command';
    cmd.textContent = run.command === null ? '(no command.txt)' : run.command;
    d.appendChild(cmd);
    const det = document.createElement('details');
    const sum = document.createElement('summary');
    sum.textContent = 'config';
    det.appendChild(sum);
    const cfg = document.createElement('pre');
    cfg.className = 'config';
    cfg.textContent = run.config === null ? '(no config.json)' : JSON.stringify(run.config, null, 2);
    det.appendChild(cfg);
    d.appendChild(det);
    runs.appendChild(d);
  }

  try {
    render();
  } catch (e) {
    state.errors.push('report: ' + e.message);
  }
  document.getElementById('log-scale').addEventListener('change', render);
  document.getElementById('smoothing').addEventListener('input', render);
  state.render = render;
  state.ready = true;
})();
