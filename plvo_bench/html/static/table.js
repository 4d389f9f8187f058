/* Sortable tables, no dependencies. Click a column header to sort (again: reverse).
   On load, "#sort=KEY" or "#sort=KEY:desc" sorts every table that has column KEY, and
   "#sort=TABLE_ID/KEY:desc" one table. Each table records its current row order in
   data-order ("|"-joined data-row keys) and its sort in data-sorted, so a headless browser's
   --dump-dom shows what the sort did. Cells: data-v holds the sort value; "-" sorts last. */
(function () {
  "use strict";

  function cellValue(td, num) {
    var v = td.getAttribute("data-v");
    if (v === null) { v = td.textContent.trim(); }
    if (v === "" || v === "-") { return null; }
    if (num) { var x = parseFloat(v); return isNaN(x) ? null : x; }
    return v.toLowerCase();
  }

  function record(table) {
    var keys = [];
    var rows = table.tBodies[0] ? table.tBodies[0].rows : [];
    for (var i = 0; i < rows.length; i++) { keys.push(rows[i].getAttribute("data-row") || String(i)); }
    table.setAttribute("data-order", keys.join("|"));
  }

  function columnOf(table, key) {
    var ths = table.tHead ? table.tHead.rows[table.tHead.rows.length - 1].cells : [];
    for (var i = 0; i < ths.length; i++) {
      if (ths[i].getAttribute("data-key") === key) { return i; }
    }
    return -1;
  }

  function sortTable(table, key, desc) {
    var col = columnOf(table, key);
    if (col < 0 || !table.tBodies[0]) { return false; }
    var ths = table.tHead.rows[table.tHead.rows.length - 1].cells;
    var num = ths[col].getAttribute("data-type") === "num";
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = cellValue(a.cells[col], num), y = cellValue(b.cells[col], num);
      if (x === null || y === null) { return x === y ? 0 : (x === null ? 1 : -1); }
      var c = x < y ? -1 : (x > y ? 1 : 0);
      return desc ? -c : c;
    });
    rows.forEach(function (r) { body.appendChild(r); });
    for (var i = 0; i < ths.length; i++) { ths[i].removeAttribute("aria-sort"); }
    ths[col].setAttribute("aria-sort", desc ? "descending" : "ascending");
    table.setAttribute("data-sorted", key + (desc ? ":desc" : ":asc"));
    record(table);
    return true;
  }

  function tables() { return Array.prototype.slice.call(document.querySelectorAll("table.sortable")); }

  function fromHash() {
    var m = /(?:^#|&)sort=([^&]+)/.exec(window.location.hash);
    if (!m) { return; }
    var spec = decodeURIComponent(m[1]).split(":");
    var target = spec[0].split("/");
    var id = target.length > 1 ? target[0] : null, key = target[target.length - 1];
    tables().forEach(function (t) {
      if (id === null || t.id === id) { sortTable(t, key, spec[1] === "desc"); }
    });
  }

  tables().forEach(function (t) {
    record(t);
    var ths = t.tHead ? t.tHead.rows[t.tHead.rows.length - 1].cells : [];
    Array.prototype.forEach.call(ths, function (th) {
      var key = th.getAttribute("data-key");
      if (!key) { return; }
      th.tabIndex = 0;
      var go = function () { sortTable(t, key, t.getAttribute("data-sorted") === key + ":asc"); };
      th.addEventListener("click", go);
      th.addEventListener("keydown", function (e) { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); go(); } });
    });
  });
  fromHash();
  window.addEventListener("hashchange", fromHash);
  document.documentElement.setAttribute("data-ready", "1");
})();
