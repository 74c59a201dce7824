(function () {
  function sortKey(cell) {
    var v = cell.getAttribute('data-v');
    if (v === null) { v = cell.textContent; }
    var n = (v === '') ? NaN : Number(v);
    return { empty: v === '', num: isNaN(n) ? null : n, text: v };
  }
  function sortBy(table, col, th) {
    var dir = th.getAttribute('aria-sort') === 'ascending' ? -1 : 1;
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (h) {
      h.removeAttribute('aria-sort');
    });
    th.setAttribute('aria-sort', dir === 1 ? 'ascending' : 'descending');
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = sortKey(a.cells[col]), y = sortKey(b.cells[col]);
      if (x.empty !== y.empty) { return x.empty ? 1 : -1; }
      if (x.num !== null && y.num !== null) { return dir * (x.num - y.num); }
      return dir * x.text.localeCompare(y.text);
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  Array.prototype.forEach.call(document.querySelectorAll('table.sortable'), function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      th.addEventListener('click', function () { sortBy(table, col, th); });
    });
  });
  var columns = document.getElementById('rr-columns');
  var summary = document.getElementById('summary-table');
  if (columns && summary) {
    var label = columns.textContent;
    columns.addEventListener('click', function () {
      var all = summary.classList.toggle('all-columns');
      columns.textContent = all ? 'Show the deciding columns only' : label;
    });
  }
  Array.prototype.forEach.call(document.querySelectorAll('.rr-player'), function (player) {
    var svg = player.querySelector('svg');
    var button = player.querySelector('button');
    var range = player.querySelector('input');
    var out = player.querySelector('output');
    var period = parseFloat(player.getAttribute('data-duration')) || 1;
    if (!svg || !svg.pauseAnimations) { return; }
    button.addEventListener('click', function () {
      if (svg.animationsPaused()) { svg.unpauseAnimations(); button.textContent = 'Pause'; }
      else { svg.pauseAnimations(); button.textContent = 'Play'; }
    });
    range.addEventListener('input', function () {
      svg.pauseAnimations();
      svg.setCurrentTime(parseFloat(range.value));
      button.textContent = 'Play';
    });
    function tick() {
      var now = svg.getCurrentTime() % period;
      if (document.activeElement !== range) { range.value = now; }
      out.textContent = 't = ' + now.toFixed(2) + ' s';
      window.requestAnimationFrame(tick);
    }
    window.requestAnimationFrame(tick);
  });
  window.addEventListener('load', function () {
    var root = document.documentElement;
    var images = document.querySelectorAll('figure img');
    var broken = 0;
    Array.prototype.forEach.call(images, function (img) {
      if (!img.complete || img.naturalWidth === 0) { broken += 1; }
    });
    root.setAttribute('data-rr-images', String(images.length));
    root.setAttribute('data-rr-broken-images', String(broken));
    root.setAttribute('data-rr-players', String(document.querySelectorAll('.rr-player').length));
    var first = document.querySelector('figure img');
    if (first) {
      var r = first.getBoundingClientRect();
      var box = [r.left + window.scrollX, r.top + window.scrollY, r.width, r.height];
      root.setAttribute('data-rr-first-figure', box.map(Math.round).join(','));
    }
    if (!root.hasAttribute('data-rr-errors')) { root.setAttribute('data-rr-errors', '0'); }
    root.setAttribute('data-rr-ready', 'yes');
  });
})();
