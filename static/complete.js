// Completion page with a study-platform URL: go back there after a few seconds, unless the
// participant chooses to stay (WCAG 2.2.1: a time limit the user can turn off). The page is
// only ever reached after the server stored the last answer, so leaving loses nothing.
(function () {
  "use strict";
  var link = document.getElementById("completion-link");
  var stay = document.getElementById("stay-button");
  var status = document.getElementById("redirect-status");
  if (!link || !stay || !status) return;
  var seconds = Number(link.getAttribute("data-redirect-seconds")) || 10;
  status.textContent = "You will be taken back to the study platform in " + seconds +
    " seconds. To read this page first, choose “Stay on this page”.";
  stay.hidden = false;
  var timer = window.setTimeout(function () { window.location.assign(link.href); }, seconds * 1000);
  stay.addEventListener("click", function () {
    window.clearTimeout(timer);
    stay.hidden = true;
    status.textContent = "You will stay on this page. Use the button above when you are ready.";
    link.focus();
  });
})();
