// The studio server's JSON API: every call carries the session's token (the page got it
// in its own URL; the server put it in a <meta> tag).

const TOKEN = document.querySelector('meta[name="studio-token"]').content;

// POST /api/OP with a JSON body; resolves to {ok, status, data} (data.error: one line).
export async function call(op, body = {}) {
  let res;
  try {
    res = await fetch(`/api/${op}`, {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Studio-Token": TOKEN },
      body: JSON.stringify(body),
      cache: "no-store",
    });
  } catch (e) {
    return { ok: false, status: 0, data: { error: `the studio server cannot be reached (${e.message}); is it still running?` } };
  }
  let data;
  try {
    data = await res.json();
  } catch (e) {
    data = { error: `the server answered ${res.status} without JSON` };
  }
  return { ok: res.ok, status: res.status, data };
}
