#pragma once
// The metadata database's thin C++ layer over SQLite: a prepared statement, a statement run, a
// transaction. Every failure throws ServiceError with SQLite's message, so a caller never
// continues past a failed write: RESOURCE_EXHAUSTED when the disk is full, INTERNAL otherwise.

#include <sqlite3.h>

#include <cstdint>
#include <string>
#include <string_view>

#include "ngpmpc/server/frame_validation.h"

namespace ngpmpc::server {

/// Throws the failure of the last call on `db`: RESOURCE_EXHAUSTED for SQLITE_FULL (the disk is
/// full), INTERNAL for everything else.
[[noreturn]] void sqliteFailure(sqlite3* db, const std::string& what);

// One prepared statement; binds by position from 1, steps, resets on destruction.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) {
    if (sqlite3_prepare_v2(db, sql, -1, &s_, nullptr) != SQLITE_OK)
      sqliteFailure(db, std::string("metadata: prepare failed: ") + sqlite3_errmsg(db));
  }
  ~Stmt() { sqlite3_finalize(s_); }
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  Stmt& bind(int i, int64_t v) {
    check(sqlite3_bind_int64(s_, i, v));
    return *this;
  }
  Stmt& bind(int i, std::string_view v) {
    check(sqlite3_bind_text(s_, i, v.data(), int(v.size()), SQLITE_TRANSIENT));
    return *this;
  }
  Stmt& blob(int i, const std::string& v) {
    check(sqlite3_bind_blob(s_, i, v.data(), int(v.size()), SQLITE_TRANSIENT));
    return *this;
  }
  /// True while there is a row.
  bool step() {
    const int rc = sqlite3_step(s_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    sqliteFailure(db_, std::string("metadata: ") + sqlite3_errmsg(db_));
  }
  void run() { step(); }
  int64_t integer(int col) const { return sqlite3_column_int64(s_, col); }
  std::string text(int col) const {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s_, col));
    return p ? std::string(p, size_t(sqlite3_column_bytes(s_, col))) : std::string();
  }
  std::string bytes(int col) const {
    const auto* p = static_cast<const char*>(sqlite3_column_blob(s_, col));
    return p ? std::string(p, size_t(sqlite3_column_bytes(s_, col))) : std::string();
  }

 private:
  void check(int rc) {
    if (rc != SQLITE_OK)
      sqliteFailure(db_, std::string("metadata: bind failed: ") + sqlite3_errmsg(db_));
  }
  sqlite3* db_;
  sqlite3_stmt* s_ = nullptr;
};

/// Runs `sql` (no results); throws as sqliteFailure does.
void exec(sqlite3* db, const char* sql);

// BEGIN IMMEDIATE .. COMMIT, rolled back when the scope is left by an exception.
class Transaction {
 public:
  explicit Transaction(sqlite3* db) : db_(db) { exec(db_, "BEGIN IMMEDIATE"); }
  ~Transaction() {
    if (!committed_) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
  void commit() {
    exec(db_, "COMMIT");
    committed_ = true;
  }

 private:
  sqlite3* db_;
  bool committed_ = false;
};

}  // namespace ngpmpc::server
