window.rrErrors = [];
function rrRecord(text) {
  window.rrErrors.push(String(text));
  document.documentElement.setAttribute('data-rr-errors', String(window.rrErrors.length));
  var box = document.getElementById('rr-errors');
  if (box) { box.textContent = window.rrErrors.join('\n'); }
}
window.addEventListener('error', function (e) {
  var t = e.target;
  if (t && t !== window && t.tagName) { rrRecord('failed to load ' + t.tagName); }
  else { rrRecord((e.message || 'error') + ' at ' + (e.lineno || '?')); }
}, true);
window.addEventListener('unhandledrejection', function (e) { rrRecord('rejection: ' + e.reason); });
(function () {
  var original = console.error;
  console.error = function () {
    rrRecord(Array.prototype.join.call(arguments, ' '));
    return original.apply(console, arguments);
  };
})();
